"""Hybrid automata: the bouncing ball and the thermostat against analytic results, edge
validation, priorities, dwell and hysteresis, invariants, rollback, and the engine fixes
(guards at t0, located edges taken on the right side, NaN guards)."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import (
    Block,
    Constant,
    Diagram,
    Edge,
    HybridAutomaton,
    Master,
    Mode,
    ParameterError,
    SimulationError,
    ZenoError,
    simulate,
)
from hycosim.automaton.blocks import Table
from hycosim.studies.examples import bouncing_ball, thermostat

from tests.automaton.engine_blocks import last_json


def test_bouncing_ball_located_matches_analytic_to_1e9():
    res = last_json("studies/examples/bouncing_ball.py")
    assert res["mode"] == "located" and len(res["impact_times"]) == 10
    exact = bouncing_ball.analytic_impacts(10)
    assert np.max(np.abs(np.array(res["impact_times"]) - exact)) < 1e-9


def test_bouncing_ball_sampled_is_seen_at_the_next_communication_point():
    res = last_json("studies/examples/bouncing_ball.py", "--sampled")
    assert res["mode"] == "sampled" and len(res["impact_times"]) == 10
    h = 1e-3
    times = np.array(res["impact_times"])
    # Every impact is on the grid, and the first is the first grid point after the exact one.
    assert np.allclose(times / h, np.round(times / h), atol=1e-6)
    t1 = bouncing_ball.analytic_impacts(1)[0]
    assert 0.0 <= times[0] - t1 < h
    # Later impacts: the late bounces shift the later flights; measured 1.09 steps at most.
    assert np.max(np.abs(times - bouncing_ball.analytic_impacts(10))) < 1.5 * h


def test_sampled_ball_impacts_are_first_samples_below_ground():
    d = Diagram([bouncing_ball.build("sampled")])
    tr = simulate(d, 1e-3, 3.0)
    h = tr["ball.x"][:, 0]
    for j in tr.jumps:
        k = int(round(j.t / 1e-3))
        assert h[k - 1] >= 0.0 and h[k] < 0.0


def test_thermostat_with_band_matches_analytic():
    res = last_json("studies/examples/thermostat.py")
    exact = thermostat.analytic_switches(120.0, 1.0)
    assert len(res["switch_times"]) == len(exact) == 43
    assert np.max(np.abs(np.array(res["switch_times"]) - exact)) < 1e-8


def test_thermostat_without_band_raises_zeno_not_hang():
    res = last_json("studies/examples/thermostat.py", "--no-band")
    assert "Zeno" in res["zeno_error"] and res["block"] == "thermostat"
    t_cross = np.log((15 - 35) / (20 - 35)) / 0.1  # first time T reaches 20 with the heater on
    assert res["t"] == pytest.approx(t_cross, abs=1e-9)
    with pytest.raises(ZenoError, match=r"more than 50 jumps within 1e-09 s at t = 2.876"):
        simulate(Diagram([thermostat.build(0.0)]), 0.01, 10.0)


# -- construction errors ------------------------------------------------------------------------
def _modes():
    return [Mode("A", flow=lambda t, x, u: -x), Mode("B", flow=lambda t, x, u: x)]


def test_edge_to_unknown_mode():
    with pytest.raises(ParameterError, match=r"edge 'A->C': unknown target mode 'C'"):
        HybridAutomaton("h", _modes(), [Edge("A", "C", lambda t, x, u: x[0])], "A", [1.0])
    with pytest.raises(ParameterError, match=r"`init_mode`: unknown mode 'Q'"):
        HybridAutomaton("h", _modes(), [], "Q", [1.0])


def test_two_unguarded_edges_out_of_one_mode():
    with pytest.raises(ParameterError, match=r"mode 'A' has two unguarded edges \('e1' and 'e2'\)"):
        HybridAutomaton("h", _modes(), [Edge("A", "B", name="e1"), Edge("A", "A", name="e2")],
                        "A", [1.0])


def test_other_validation():
    with pytest.raises(ParameterError, match=r"`direction` must be \+1 or -1; got 0"):
        HybridAutomaton("h", _modes(), [Edge("A", "B", lambda t, x, u: 0, direction=0)], "A", [1])
    with pytest.raises(ParameterError, match=r"hysteresis` must be a number >= 0; got -1"):
        HybridAutomaton("h", _modes(), [Edge("A", "B", lambda t, x, u: 0, hysteresis=-1)], "A",
                        [1])
    with pytest.raises(ParameterError, match=r"`semantics` must be 'sampled' or 'located'"):
        HybridAutomaton("h", _modes(), [], "A", [1.0], semantics="exact")
    with pytest.raises(ParameterError, match=r"the mode name 'A' is used twice"):
        HybridAutomaton("h", _modes() + [Mode("A")], [], "A", [1.0])
    with pytest.raises(ParameterError, match=r"unknown inner block 'mpc'"):
        HybridAutomaton("h", [Mode("A", active=("mpc",))], [], "A", [1.0])


# -- semantics details --------------------------------------------------------------------------
def test_priority_then_declaration_order():
    always = lambda t, x, u: 1.0  # noqa: E731
    modes = [Mode("A"), Mode("B"), Mode("C")]
    low_first = [Edge("A", "B", always, name="low"), Edge("A", "C", always, priority=1,
                                                          name="high")]
    h = HybridAutomaton("h", modes, low_first, "A", [0.0])
    simulate(Diagram([h]), 0.1, 0.2)
    assert h.jumps[0].edge == "high"
    same = [Edge("A", "B", always, name="first"), Edge("A", "C", always, name="second")]
    h = HybridAutomaton("h", modes, same, "A", [0.0])
    simulate(Diagram([h]), 0.1, 0.2)
    assert h.jumps[0].edge == "first"


def test_timed_edge_fires_at_its_exact_dwell_time_when_located():
    modes = [Mode("A", flow=lambda t, x, u: np.array([1.0])),
             Mode("B", flow=lambda t, x, u: np.array([0.0]))]
    h = HybridAutomaton("h", modes, [Edge("A", "B", dwell=0.237)], "A", [0.0],
                        semantics="located")
    tr = simulate(Diagram([h]), 0.1, 1.0)
    assert h.jumps[0].t == pytest.approx(0.237, abs=1e-12)
    assert tr["h.x"][-1, 0] == pytest.approx(0.237, abs=1e-12)


def test_dwell_blocks_chattering_in_sampled_mode():
    """A guard that flips every sample switches only once per dwell time."""
    flip = lambda t, x, u: 1.0 if round(t / 0.01) % 2 == 0 else -1.0  # noqa: E731
    edges = [Edge("A", "B", flip, dwell=0.1), Edge("B", "A", flip, direction=-1, dwell=0.1)]
    h = HybridAutomaton("h", [Mode("A"), Mode("B")], edges, "A", [0.0])
    simulate(Diagram([h]), 0.01, 1.0)
    gaps = np.diff([j.t for j in h.jumps])
    assert len(h.jumps) >= 5 and np.all(gaps >= 0.1 - 1e-12)


def test_hysteresis_band_in_sampled_mode():
    """Guard s(t) = sin t: up at s > 0.5, down at s < -0.5."""
    s = lambda t, x, u: np.sin(t)  # noqa: E731
    edges = [Edge("LO", "HI", s, +1, hysteresis=0.5), Edge("HI", "LO", s, -1, hysteresis=0.5)]
    h = HybridAutomaton("h", [Mode("LO"), Mode("HI")], edges, "LO", [0.0])
    simulate(Diagram([h]), 1e-3, 7.0)
    times = [j.t for j in h.jumps]
    exact = [np.pi / 6, np.pi + np.pi / 6, 2 * np.pi + np.pi / 6]
    assert len(times) == 3 and np.allclose(times, exact, atol=1e-3)


def test_invariant_violation_is_an_error():
    m = Mode("A", flow=lambda t, x, u: np.array([1.0]), invariant=lambda t, x, u: 0.5 - x[0])
    h = HybridAutomaton("h", [m], [], "A", [0.0])
    with pytest.raises(SimulationError, match=r"invariant of mode 'A' is violated at t = 0.6"):
        simulate(Diagram([h]), 0.1, 1.0)


def test_rollback_redoes_a_step_bit_identically():
    h = bouncing_ball.build("located")
    h.initialize(0.0)
    for k in range(400):
        h.do_step(k * 1e-3, 1e-3)
    snap = h.get_state()
    h.do_step(0.4, 0.2)  # crosses the first impact
    after, jumps = h.x.copy(), list(h.jumps)
    h.set_state(snap)
    assert h.jumps == [] and h.mode == "FALL"
    h.do_step(0.4, 0.2)
    assert np.array_equal(h.x, after) and h.jumps == jumps


def test_inner_blocks_run_only_in_their_mode():
    class Counter(Block):
        def __init__(self, name):
            super().__init__(name, {"r": 1}, {"n": 1}, feedthrough=True)
            self.steps = 0

        def output(self, t):
            self.y["n"] = np.array([self.steps + self.u["r"][0]])

        def do_step(self, t, h):
            self.steps += 1

    a, b = Counter("a"), Counter("b")
    modes = [Mode("A", active=("a",), output=lambda t, x, u: {"y": a.y["n"]}),
             Mode("B", active=("b",), output=lambda t, x, u: {"y": -b.y["n"]})]
    h = HybridAutomaton("h", modes, [Edge("A", "B", lambda t, x, u: t - 0.45)], "A",
                        inputs={"r": 1}, outputs={"y": 1}, feedthrough=True,
                        blocks={"a": a, "b": b})
    d = Diagram([Constant("r", [100.0]), h])
    d.connect("r.out", "h.r")
    tr = simulate(d, 0.1, 1.0)
    assert a.steps == 5 and b.steps == 5  # A for t = 0..0.4, B from 0.5 on
    assert tr["h.y"][4, 0] == 104.0 and tr["h.y"][5, 0] == -100.0
    assert list(tr.modes["h"]) == [0] * 5 + [1] * 6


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
