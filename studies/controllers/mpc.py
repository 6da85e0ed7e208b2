"""``controller.kind = "mpc"``: the linear MPC on the attitude error model (the paper's
primary controller), table ``[controller.mpc]``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hycosim.automaton.exceptions import ParameterError

from ..schema import at_least_one, key, nonnegative, one_of, positive
from ._registry import Architecture, Context, Knob, Model, register

__all__ = ["MAX_MPC_BYTES", "MPCSettings", "mpc_design"]

#: The largest condensed MPC (about 8 (Np n)(Np n + 2 Np m) bytes for the attitude model,
#: n = 6, m = 3): 256 MiB. The paper's Np = 20 needs 0.1 MiB; Np = 600 builds in ~15 s.
MAX_MPC_BYTES = 256 * 2**20


@dataclass(frozen=True)
class MPCSettings:
    """``[controller.mpc]``: the prediction model's horizons, weights and QP solver."""

    Np: int = key(20, at_least_one, doc="the prediction horizon")
    Nc: int = key(15, at_least_one, doc="the control horizon (<= Np)")
    q_angle: float = key(1000.0, nonnegative, doc="the angle weight")
    q_rate: float = key(10.0, nonnegative, doc="the rate weight")
    r_rate: float = key(1.0, positive, doc="the input-rate weight")
    solver: str = key("daqp", one_of("daqp", "quadprog"), doc="the QP solver")

    def check(self, where: str) -> None:
        """Rules across the fields: ``Nc <= Np`` and a condensed problem of a sane size."""
        if self.Nc > self.Np:
            raise ParameterError(f"scenario key `{where}.Nc` must be <= `{where}.Np` = "
                                 f"{self.Np}; got {self.Nc}.")
        nx, nu = 6, 3
        need = 8.0 * (self.Np * nx) * (self.Np * nx + 2 * self.Np * nu) \
            + 8.0 * (self.Nc * nu) ** 2
        if need > MAX_MPC_BYTES:
            raise ParameterError(f"scenario key `{where}.Np` = {self.Np} means condensed MPC "
                                 f"matrices of about {need / 2**20:.3g} MiB; the limit is "
                                 f"{MAX_MPC_BYTES / 2**20:.3g} MiB.")


def mpc_problem(s: MPCSettings, m: Model) -> dict:
    """The keywords of :class:`~components.control.mpc.LinearMPC` for ``s`` (the tube's
    nominal problem takes the same): horizons, weights, both bounds, the solver, with
    offset-free prediction the estimated torque disturbance entering as E = B, and the
    state bounds where set (soft for the MPC, hard and tightened for the tube)."""
    A, B = m.error_model()
    tau, du = m.bounds()
    return dict(Np=s.Np, Nc=s.Nc, Q=np.diag([s.q_angle] * 3 + [s.q_rate] * 3),
                R=s.r_rate * np.eye(3), u_min=-tau, u_max=tau, du_min=-du, du_max=du,
                solver=s.solver, E=B if m.offset_free else None, dt=m.dt, **m.state_bounds())


def mpc_design(s: MPCSettings, m: Model):
    """The MPC of ``s`` (a :class:`~components.control.mpc.LinearMPC`)."""
    from hycosim.components.control.mpc import LinearMPC

    A, B = m.error_model()
    # state bounds (issue 32): soft with the exact penalty, so the MPC stays feasible
    return LinearMPC(A, B, **mpc_problem(s, m), soft=bool(m.state_bounds()))


def _block(ctx: Context, name: str, instances: int | None):
    from hycosim.components.control.blocks import MPCController

    designs = [c.design(mpc_design, "mpc") for c in ctx.each()]
    return MPCController(name, designs if ctx.tunings else designs[0], instances=instances,
                         period=ctx.sc.dt, groups=ctx.group_sizes)


#: The nominal problem's knobs (the tube's and the hybrid's spaces reuse them with their
#: table's prefix). ``r_rate`` is left out: scaling every weight leaves the MPC's law
#: unchanged, so only the weights' ratios to it matter.
def mpc_space(table: str) -> tuple[Knob, ...]:
    p = f"controller.{table}."
    return (Knob(p + "Np", 10, 60, integer=True), Knob(p + "Nc", 1, 10, integer=True),
            Knob(p + "q_angle", 10.0, 1e5, log=True), Knob(p + "q_rate", 1e-2, 1e3, log=True))


register(Architecture(
    "mpc", MPCSettings, _block, label="MPC only", style=("C0", "s"), space=mpc_space("mpc"),
    doc="the linear MPC", mode_code=0, groups=True,  # MODE_CODES["MPC"]: the hybrid's MPC mode
    legacy={k: k for k in ("Np", "Nc", "q_angle", "q_rate", "r_rate", "solver")}))
