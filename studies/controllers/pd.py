"""``controller.kind = "pd"``: a PD on the attitude error, clipped onto both bounds, table
``[controller.pd]``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..schema import key, positive
from ._registry import Architecture, Context, Knob, register

__all__ = ["PDSettings", "saturated_feedback"]


@dataclass(frozen=True)
class PDSettings:
    """``[controller.pd]``: the gains I omega^2 and 2 zeta omega I per axis."""

    omega: float = key(30.0, positive, doc="the natural frequency: gain I omega^2",
                       unit="rad/s")
    zeta: float = key(1.0, positive, doc="the damping (gain 2 zeta omega I)")


def saturated_feedback(ctx: Context, name: str, K, instances: int | None):
    """u = K xi clipped onto both bounds (every MPC-family input is); with tuning groups
    ``K`` holds one gain per group (:attr:`Context.tunings`)."""
    from hycosim.components.control.feedback import SaturatedFeedback

    tau, du = ctx.model.bounds()
    return SaturatedFeedback(name, K, -tau, tau, -du, du, instances=instances,
                             period=ctx.sc.dt, groups=ctx.group_sizes)


def _gain(ctx: Context):
    s: PDSettings = ctx.settings("pd")
    I = ctx.params.inertia  # noqa: E741 (the inertia's name in the model)
    return -np.hstack([np.diag(I * s.omega ** 2), np.diag(2.0 * s.zeta * s.omega * I)])


def _block(ctx: Context, name: str, instances: int | None):
    gains = [_gain(c) for c in ctx.each()]
    return saturated_feedback(ctx, name, gains if ctx.tunings else gains[0], instances)


register(Architecture(
    "pd", PDSettings, _block, label="PD on the error", style=("C2", "^"), classical=True,
    doc="a PD on the attitude error", mode_code=2, groups=True,
    space=(Knob("controller.pd.omega", 5.0, 80.0, log=True),
           Knob("controller.pd.zeta", 0.3, 2.0)),
    legacy={"pd_omega": "omega", "pd_zeta": "zeta"}))
