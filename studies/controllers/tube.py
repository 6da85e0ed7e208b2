"""``controller.kind = "tube"``: the tube MPC (a nominal MPC, an ancillary LQR feedback
and the mRPI set of the disturbance bound W), table ``[controller.tube]``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..schema import key, nonnegative, positive
from ._registry import Architecture, Context, Knob, Model, register
from .mpc import MPCSettings, mpc_problem, mpc_space

__all__ = ["TubeSettings", "tube_design"]


@dataclass(frozen=True)
class TubeSettings(MPCSettings):
    """``[controller.tube]``: the nominal MPC's keys (as ``[controller.mpc]``'s) and the
    ancillary LQR's weights; W is ``disturbance.tube_noise_bound``."""

    lqr_q_angle: float = key(2000.0, nonnegative, doc="the ancillary LQR's angle weight")
    lqr_q_rate: float = key(20.0, nonnegative, doc="the ancillary LQR's rate weight")
    lqr_r: float = key(0.05, positive, doc="the ancillary LQR's input weight")


def ancillary_weights(q_angle: float, q_rate: float, r: float) -> tuple[np.ndarray, np.ndarray]:
    """The LQR's ``(Q, R)`` on the attitude error (angles, rates) and the torque."""
    return np.diag([q_angle] * 3 + [q_rate] * 3), r * np.eye(3)


def tube_design(s: TubeSettings, m: Model):
    """The tube MPC of ``s`` (a :class:`~components.control.tube.TubeMPC`); W per state
    from the bound on the attitude accelerations over one step."""
    from hycosim.components.control.tube import TubeMPC

    A, B = m.error_model()
    n_bar = np.array(m.tube_noise_bound, dtype=float)
    w_bar = np.concatenate([0.5 * m.dt ** 2 * n_bar, m.dt * n_bar])
    Qk, Rk = ancillary_weights(s.lqr_q_angle, s.lqr_q_rate, s.lqr_r)
    return TubeMPC(A, B, **mpc_problem(s, m), w_bar=w_bar, Qk=Qk, Rk=Rk)


def tube_of(ctx: Context):
    return ctx.design(tube_design, "tube")


def _block(ctx: Context, name: str, instances: int | None):
    from hycosim.components.control.blocks import TubeController

    designs = [tube_of(c) for c in ctx.each()]
    return TubeController(name, designs if ctx.tunings else designs[0], instances=instances,
                          period=ctx.sc.dt, groups=ctx.group_sizes)


#: The ancillary gain's knobs; ``lqr_r`` is left out (only the weights' ratios set K).
ANCILLARY = (Knob("controller.tube.lqr_q_angle", 50.0, 5e4, log=True),
             Knob("controller.tube.lqr_q_rate", 0.1, 1e3, log=True))

register(Architecture(
    "tube", TubeSettings, _block, label="tube-MPC only", style=("C3", "D"),
    space=mpc_space("tube") + ANCILLARY, doc="the tube MPC", tube=tube_of, groups=True,
    mode_code=1,  # MODE_CODES["TUBE"]: the hybrid's TUBE mode
    legacy={k: k for k in ("Np", "Nc", "q_angle", "q_rate", "r_rate", "solver", "lqr_q_angle",
                           "lqr_q_rate", "lqr_r")}))
