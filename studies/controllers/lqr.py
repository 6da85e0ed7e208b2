"""``controller.kind = "lqr"``: the discrete LQR on the attitude error, clipped onto both
bounds (its own table ``[controller.lqr]``; the defaults are the tube's ancillary gain)."""

from __future__ import annotations

from dataclasses import dataclass

from ..schema import key, nonnegative, positive
from ._registry import Architecture, Context, Knob, Model, register
from .pd import saturated_feedback
from .tube import ancillary_weights

__all__ = ["LQRSettings", "lqr_design"]


@dataclass(frozen=True)
class LQRSettings:
    """``[controller.lqr]``: the LQR's weights."""

    q_angle: float = key(2000.0, nonnegative, doc="the angle weight")
    q_rate: float = key(20.0, nonnegative, doc="the rate weight")
    r: float = key(0.05, positive, doc="the input weight")


def lqr_design(s: LQRSettings, m: Model):
    """The gain K (3 x 6) of u = K xi."""
    from hycosim.components.control.tube import lqr_gain

    A, B = m.error_model()
    return lqr_gain(A, B, *ancillary_weights(s.q_angle, s.q_rate, s.r))


def _block(ctx: Context, name: str, instances: int | None):
    gains = [c.design(lqr_design, "lqr") for c in ctx.each()]
    return saturated_feedback(ctx, name, gains if ctx.tunings else gains[0], instances)


register(Architecture(
    "lqr", LQRSettings, _block, label="LQR, clipped", style=("C7", "X"),
    doc="the LQR gain clipped onto the bounds", mode_code=3, groups=True,
    # r is left out: only the weights' ratios set the gain.
    space=(Knob("controller.lqr.q_angle", 50.0, 1e5, log=True),
           Knob("controller.lqr.q_rate", 0.1, 1e3, log=True)),
    legacy={"lqr_q_angle": "q_angle", "lqr_q_rate": "q_rate", "lqr_r": "r"}))
