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

    each = ctx.each()
    sets: list[HybridSettings] = [c.settings("hybrid") for c in each]
    mpcs = [c.design(mpc_design, "mpc") for c in each]
    tubes = [tube_of(c) for c in each]
    laws = {s.switching for s in sets}
    if len(laws) > 1:
        raise ParameterError(f"tuning groups of one hybrid need one switching law; got "
                             f"{sorted(laws)}.")
    if sets[0].switching != "error":
        return _switching_law(ctx, sets, name, mpcs, tubes, instances)
    if not ctx.tunings:
        s = sets[0]
        return attitude_switch(name, mpcs[0], tubes[0], ctx.sc.dt, eps=s.eps,
                               hysteresis=s.hysteresis, dwell=s.dwell,
                               dwell_edges=s.dwell_edges, instances=instances)
    return attitude_switch(name, mpcs, tubes, ctx.sc.dt, eps=[s.eps for s in sets],
                           hysteresis=[s.hysteresis for s in sets],
                           dwell=[s.dwell for s in sets],
                           dwell_edges=[s.dwell_edges for s in sets], instances=instances,
                           groups=ctx.group_sizes)


def _switching_law(ctx: Context, sets: list[HybridSettings], name: str, mpcs, tubes,
                   instances):
    """The hybrid with one of the alternative laws of ``switching``
    (:mod:`components.control.switching_laws`) in place of the paper's error guard (one
    setting, design and tube per tuning group with :attr:`Context.tunings`)."""
    import numpy as np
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

    dt, groups = ctx.sc.dt, ctx.group_sizes
    one = groups is None
    ctrls = {"MPC": MPCController(f"{name}_mpc", mpcs[0] if one else mpcs,
                                  instances=instances, period=dt, groups=groups),
             "TUBE": TubeController(f"{name}_tube", tubes[0] if one else tubes,
                                    instances=instances, period=dt, groups=groups)}
    law = sets[0].switching
    levels = [s.switch_level for s in sets]

    def per_instance(vals: list):  # one number for one group, else one per agent
        return vals[0] if one else np.repeat(np.array(vals, dtype=float), groups)

    if law == "random":  # each agent's schedule from its noise seed: paired across controllers
        guard = RandomShareGuard(levels[0] if one else levels,
                                 sets[0].switch_period if one else
                                 [s.switch_period for s in sets],
                                 [v + 7 for v in ctx.seeds], ctx.sc.duration, groups=groups)
        band, dwell = 0.0, 0.0
    else:
        if law == "constraint":
            guard = ConstraintActivityGuard(mpcs[0] if one else mpcs, ctrls["MPC"],
                                            levels[0] if one else levels, groups=groups)
        else:
            guard = DisturbanceGuard(mpcs[0].A, mpcs[0].B, tubes[0].w_bar, ctrls["MPC"],
                                     per_instance(levels), dt)
        band = per_instance([0.1 * v for v in levels])
        dwell = per_instance([s.dwell for s in sets])
    edges = [Edge("MPC", "TUBE", guard, +1, hysteresis=band, dwell=dwell, name="mpc_to_tube"),
             Edge("TUBE", "MPC", guard, -1, hysteresis=band, dwell=dwell, name="tube_to_mpc")]
    return SwitchingController(name, ctrls, edges, "MPC")


register(Architecture(
    "hybrid", HybridSettings, _block, label="hybrid (error guard)", style=("C1", "o"),
    uses=("mpc", "tube"), tube=tube_of, switched=True, groups=True, group_by=("switching",),
    doc="the switch between MPC and tube MPC",
    # The two modes' knobs come first (space() adds the used tables'); the guard's here.
    space=(Knob("controller.hybrid.eps", 1e-4, 1e-2, log=True),
           Knob("controller.hybrid.hysteresis", 0.0, 5e-4),
           Knob("controller.hybrid.dwell", 0.0, 2.0)),
    legacy={k: k for k in ("eps", "hysteresis", "dwell", "dwell_edges", "switching",
                           "switch_level", "switch_period")}))
