"""HybridAutomaton fixes: guards first evaluated with the inputs of t0, located
edges taken on the event's right side, NaN guards are errors."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import Diagram, Master, SimulationError, simulate
from hycosim.automaton.blocks import Table
from hycosim.automaton.hybrid import Edge, HybridAutomaton, Mode


def _low_watcher(**kw) -> HybridAutomaton:
    """Jumps HIGH -> LOW when its input drops below 1."""
    return HybridAutomaton("w", [Mode("HIGH"), Mode("LOW")],
                           [Edge("HIGH", "LOW", lambda t, x, u: u["u"][0] - 1.0, -1)], "HIGH",
                           inputs={"u": 1}, **kw)


@pytest.mark.parametrize("kw,locate", [({"feedthrough": True, "semantics": "located"}, True),
                                       ({"feedthrough": True}, False)])
def test_guards_are_first_evaluated_with_the_inputs_of_t0(kw, locate):
    """The input is 2 - t: the guard holds from t = 1 on. Evaluated before the inputs are
    set (u = 0), the watcher used to jump at t = 0 and miss the real crossing."""
    d = Diagram([Table("ramp", [0.0, 2.0], [[2.0], [0.0]]), _low_watcher(**kw)])
    d.connect("ramp.out", "w.u")
    tr = Master(d, 0.1, event_location=locate).run(2.0)
    assert len(tr.jumps) == 1 and tr.modes["w"][0] == 0
    if locate:
        assert abs(tr.jumps[0].t - 1.0) < 1e-9
    else:
        assert tr.jumps[0].t == pytest.approx(1.1)  # first sample with u < 1


def test_a_located_edge_is_taken_on_the_right_side_so_the_reverse_guard_does_not_fire():
    g = lambda t, x, u: x[0] - 0.55  # noqa: E731
    h = HybridAutomaton("h", [Mode("A", flow=lambda t, x, u: np.array([1.0])),
                              Mode("B", flow=lambda t, x, u: np.array([1.0]))],
                        [Edge("A", "B", g, +1, name="up"), Edge("B", "A", g, -1, name="down")],
                        "A", [0.0], semantics="located")
    tr = simulate(Diagram([h]), 0.1, 1.0)  # no ZenoError without a band
    assert [j.edge for j in tr.jumps] == ["up"]
    assert tr.jumps[0].guard > 0 and abs(tr.jumps[0].t - 0.55) < 1e-12


def test_a_nan_guard_is_an_error_naming_automaton_edge_and_time():
    """A sensor that reads NaN from t = 0.25 on (e.g. a failed FMU output)."""
    g = lambda t, x, u: np.nan if t > 0.25 else 1.0  # noqa: E731
    h = HybridAutomaton("w", [Mode("HIGH"), Mode("LOW")], [Edge("HIGH", "LOW", g, -1)], "HIGH")
    with pytest.raises(SimulationError, match=r"automaton 'w': the guard of edge 'HIGH->LOW' "
                                              r"is NaN at t = 0.3 s in mode 'HIGH'"):
        simulate(Diagram([h]), 0.1, 1.0)


def test_a_first_settle_inside_the_first_step_survives_the_masters_rollback():
    """``a`` (no feedthrough) settles at the start of its first step and jumps at t0; the
    crossing of ``b`` in that step makes the master roll both back and redo the step: the
    pending first settle is part of the state, so ``a`` jumps again in the redo."""
    a = HybridAutomaton("a", [Mode("HIGH"), Mode("LOW")],
                        [Edge("HIGH", "LOW", lambda t, x, u: 1.0, name="fall")], "HIGH",
                        semantics="located")
    b = HybridAutomaton("b", [Mode("LOW"), Mode("HIGH")],
                        [Edge("LOW", "HIGH", lambda t, x, u: u["u"][0] - 1.0, name="rise")],
                        "LOW", inputs={"u": 1}, semantics="located", feedthrough=True)
    d = Diagram([Table("ramp", [0.0, 2.0], [[0.5], [2.5]]), a, b])
    d.connect("ramp.out", "b.u")
    tr = Master(d, 1.0, event_location=True).run(2.0)
    assert [(j.block, j.edge, round(j.t, 9)) for j in tr.jumps] == [("a", "fall", 0.0),
                                                                   ("b", "rise", 0.5)]
