"""``controller.kind = "nmpc"``: the Gauss-Newton NMPC on the nonlinear attitude error
model (gyroscopic terms, RK4, the QP under hard bounds on u and du, Armijo), table
``[controller.nmpc]``: the MPC's horizons and weights, plus its iteration cap.

The fleet's agents are solved at once (:meth:`GaussNewtonMPC.solve_rows
<components.quadrotor.nmpc.GaussNewtonMPC.solve_rows>`). It has no disturbance input
and no state bounds: a scenario with ``controller.offset_free`` or
``controller.angle_bound`` / ``rate_bound`` is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hycosim.automaton.exceptions import ParameterError

from ..schema import at_least_one, key, nonnegative, positive
from ._registry import Architecture, Context, Knob, Model, register
from .mpc import mpc_space

__all__ = ["NMPCSettings", "nmpc_design"]


@dataclass(frozen=True)
class NMPCSettings:
    """``[controller.nmpc]``: the horizons and weights of ``[controller.mpc]`` (same
    defaults) and the Gauss-Newton iteration cap."""

    Np: int = key(20, at_least_one, doc="the prediction horizon")
    Nc: int = key(15, at_least_one, doc="the control horizon (<= Np)")
    q_angle: float = key(1000.0, nonnegative, doc="the angle weight")
    q_rate: float = key(10.0, nonnegative, doc="the rate weight")
    r_rate: float = key(1.0, positive, doc="the input-rate weight")
    max_iter: int = key(20, at_least_one, doc="the Gauss-Newton iterations per sample, at most")

    def check(self, where: str) -> None:
        """``Nc <= Np``."""
        if self.Nc > self.Np:
            raise ParameterError(f"scenario key `{where}.Nc` must be <= `{where}.Np` = "
                                 f"{self.Np}; got {self.Nc}.")


def nmpc_design(s: NMPCSettings, m: Model):
    """The :class:`~components.quadrotor.nmpc.GaussNewtonMPC` of ``s`` (Armijo)."""
    from hycosim.components.quadrotor.nmpc import GaussNewtonMPC

    if m.offset_free:
        raise ParameterError("`controller.kind` = 'nmpc' has no disturbance input: it needs "
                             "`controller.offset_free` = false; got true.")
    if m.state_bounds():
        raise ParameterError(f"`controller.kind` = 'nmpc' has no state bounds: it needs "
                             f"`controller.angle_bound` and `rate_bound` all 0; got "
                             f"{list(m.state_bound)}.")
    tau, du = m.bounds()
    Q = np.diag([s.q_angle] * 3 + [s.q_rate] * 3)
    return GaussNewtonMPC(m.params.inertia, m.dt, s.Np, s.Nc, Q, s.r_rate * np.eye(3),
                          -tau, tau, -du, du, max_iter=s.max_iter)


def _block(ctx: Context, name: str, instances: int | None):
    from hycosim.components.quadrotor.nmpc import NMPCController

    designs = [c.design(nmpc_design, "nmpc") for c in ctx.each()]
    return NMPCController(name, designs if ctx.tunings else designs[0], instances=instances,
                          period=ctx.sc.dt, groups=ctx.group_sizes)


register(Architecture(
    "nmpc", NMPCSettings, _block, label="NMPC (Gauss-Newton)", style=("m", "D"),
    doc="the Gauss-Newton NMPC with the gyroscopic terms", mode_code=5, groups=True,
    space=mpc_space("nmpc") + (Knob("controller.nmpc.max_iter", 1, 20, integer=True),)))
