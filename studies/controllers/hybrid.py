"""``controller.kind = "hybrid"``: the paper's switch between the MPC (``[controller.mpc]``)
and the tube MPC (``[controller.tube]``), table ``[controller.hybrid]``: the error guard
with hysteresis and dwell, or one of the alternative switching laws."""

from __future__ import annotations

from dataclasses import dataclass

from hycosim.automaton.exceptions import ParameterError

from ..schema import key, nonnegative, one_of, positive
from ._registry import Architecture, Context, Knob, register
from .mpc import mpc_design
from .tube import tube_of

__all__ = ["HybridSettings"]


@dataclass(frozen=True)
class HybridSettings:
    """``[controller.hybrid]``: the guard between the two modes."""

    eps: float = key(0.0007, positive, doc="the guard ||e_Theta||_inf - eps", unit="rad")
    hysteresis: float = key(0.0001, nonnegative, doc="the guard's hysteresis", unit="rad")
    dwell: float = key(0.5, nonnegative, doc="the least time in a mode", unit="s")
    dwell_edges: str = key("both", one_of("both", "to-mpc"),
                           doc="the dwell holds on both switches, or on TUBE -> MPC only")
    switching: str = key("error", one_of("error", "constraint", "disturbance", "random"),
                         doc="the law: the guard on the error; the MPC plan using more than "
                             "switch_level of a bound; the filtered model residual over the "
                             "tube's W above switch_level; a seeded random share")
    switch_level: float = key(0.5, positive, doc="the constraint, disturbance or random law's "
                                                 "level (random: in (0, 1])")
    switch_period: float = key(0.5, positive, doc="the random law's slot length", unit="s")

    def check(self, where: str) -> None:
        if self.switching == "random" and self.switch_level > 1.0:
            raise ParameterError(f"scenario key `{where}.switch_level` is the tube's time "
                                 f"share with switching = 'random' and must be in (0, 1]; got "
                                 f"{self.switch_level!r}.")


def _block(ctx: Context, name: str, instances: int | None):
    from hycosim.components.quadrotor.attitude import attitude_switch

    s: HybridSettings = ctx.settings("hybrid")
    mpc, tube = ctx.design(mpc_design, "mpc"), tube_of(ctx)
    if s.switching != "error":
        return _switching_law(ctx, s, name, mpc, tube, instances)
    return attitude_switch(name, mpc, tube, ctx.sc.dt, eps=s.eps, hysteresis=s.hysteresis,
                           dwell=s.dwell, dwell_edges=s.dwell_edges, instances=instances)


def _switching_law(ctx: Context, s: HybridSettings, name: str, mpc, tube, instances):
    """The hybrid with one of the alternative laws of ``switching``
    (:mod:`components.control.switching_laws`) in place of the paper's error guard."""
    from hycosim.automaton.hybrid import Edge
    from hycosim.components.control.blocks import (
        MPCController,
        SwitchingController,
        TubeController,
    )
    from hycosim.components.control.switching_laws import (
        ConstraintActivityGuard,
        DisturbanceGuard,
        RandomShareGuard,
    )

    dt = ctx.sc.dt
    ctrls = {"MPC": MPCController(f"{name}_mpc", mpc, instances=instances, period=dt),
             "TUBE": TubeController(f"{name}_tube", tube, instances=instances, period=dt)}
    level, law = s.switch_level, s.switching
    if law == "random":  # each agent's schedule from its noise seed: paired across controllers
        guard = RandomShareGuard(level, s.switch_period, [v + 7 for v in ctx.seeds],
                                 ctx.sc.duration)
        band, dwell = 0.0, 0.0
    else:
        guard = ConstraintActivityGuard(mpc, ctrls["MPC"], level) if law == "constraint" else \
            DisturbanceGuard(mpc.A, mpc.B, tube.w_bar, ctrls["MPC"], level, dt)
        band, dwell = 0.1 * level, s.dwell
    edges = [Edge("MPC", "TUBE", guard, +1, hysteresis=band, dwell=dwell, name="mpc_to_tube"),
             Edge("TUBE", "MPC", guard, -1, hysteresis=band, dwell=dwell, name="tube_to_mpc")]
    return SwitchingController(name, ctrls, edges, "MPC")


register(Architecture(
    "hybrid", HybridSettings, _block, label="hybrid (error guard)", style=("C1", "o"),
    uses=("mpc", "tube"), tube=tube_of, switched=True, doc="the switch between MPC and tube MPC",
    # The two modes' knobs come first (space() adds the used tables'); the guard's here.
    space=(Knob("controller.hybrid.eps", 1e-4, 1e-2, log=True),
           Knob("controller.hybrid.hysteresis", 0.0, 5e-4),
           Knob("controller.hybrid.dwell", 0.0, 2.0)),
    legacy={k: k for k in ("eps", "hysteresis", "dwell", "dwell_edges", "switching",
                           "switch_level", "switch_period")}))
