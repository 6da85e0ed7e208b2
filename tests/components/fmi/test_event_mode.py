"""FMI 3.0 co-simulation with Event Mode and early return under the master's event
location: the FMUs ``bounce`` (a bouncing ball whose impacts the FMU locates inside its
RK4 sub-steps) and ``stair`` (time events between communication points), against closed
forms; the same FMUs with Event Mode switched off; a pure-Python eventful block for the
engine's error paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hycosim.automaton import Diagram, Edge, HybridAutomaton, Master, Mode, ODEBlock
from hycosim.automaton.block import Block
from hycosim.automaton.exceptions import FMUError, ParameterError, SimulationError
from hycosim.automaton.trace import Trace
from hycosim.components.fmi import FMUBlock
from hycosim.fmus.build import build_model

G, E, V_MIN, H0 = 9.81, 0.7, 0.1, 1.0


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    out = tmp_path_factory.mktemp("event_fmus")
    built: dict[str, object] = {}

    def get(model: str):
        if model not in built:
            built[model] = build_model(model, 3, out)
        return built[model]
    return get


def impacts(t_stop: float = 10.0):
    """The closed form: ``(t_k, v before, v after)`` of every impact of a ball dropped
    from H0 at rest (flights of 2 v / g between them; at rest below V_MIN)."""
    t, v, out = math.sqrt(2 * H0 / G), math.sqrt(2 * G * H0), []
    while t <= t_stop:
        after = E * v
        out.append((t, -v, after if after >= V_MIN else 0.0))
        if after < V_MIN:
            break
        t, v = t + 2 * after / G, after
    return out


def ball_diagram(path, **kw):
    """The ball and a clock block (x' = 1): the clock is rolled back and stepped to each
    event the ball's doStep returns at."""
    clock = ODEBlock("clock", lambda t, x, u: np.ones(1), [0.0])
    return Diagram([FMUBlock("ball", path, **kw), clock])


def test_bounce_times_are_exact_with_a_half_second_macro_step(fmu):
    tr = Master(ball_diagram(fmu("bounce")), 0.5, event_location=True).run(3.0)
    exact = impacts(3.0)
    assert len(exact) == 11 and len(tr.events) == 11
    t = np.array([e.t for e in tr.events])
    pre = np.array([e.pre["ball.v"][0] for e in tr.events])
    post = np.array([e.post["ball.v"][0] for e in tr.events])
    tk, vm, vp = (np.array(c) for c in zip(*exact, strict=True))
    # the FMU brackets each impact to 1e-14 s; RK4 is exact for the flight
    assert np.max(np.abs(t - tk)) < 1e-6
    assert np.max(np.abs(t - tk)) < 1e-12  # what it is (measured: about 1e-14)
    np.testing.assert_allclose(pre, vm, rtol=1e-9)
    np.testing.assert_allclose(post, vp, rtol=1e-9, atol=1e-12)
    # the height is 0 at each impact, before and after; the counter steps by one
    assert all(abs(e.pre["ball.h"][0]) < 1e-9 and e.post["ball.h"][0] == 0.0
               for e in tr.events)
    assert [e.post["ball.bounces"][0] - e.pre["ball.bounces"][0] for e in tr.events] == \
        [1.0] * 11
    # the rest of the diagram went to the event time: the clock there reads t_k
    assert all(abs(e.pre["clock.y"][0] - e.t) < 1e-12 for e in tr.events)
    assert all(e.blocks == ("ball",) and e.rounds == 1 and "doStep event" in e.causes[0]
               for e in tr.events)
    # the communication points stay on the grid
    np.testing.assert_allclose(tr.t, np.arange(7) * 0.5)
    np.testing.assert_allclose(tr["clock.y"][:, 0], tr.t, atol=1e-12)


def test_superdense_rows_hold_both_velocities_at_each_bounce(fmu):
    tr = Master(ball_diagram(fmu("bounce")), 0.5, event_location=True).run(3.0)
    sd = tr.superdense()
    assert len(sd.t) == len(tr.t) + 2 * len(tr.events) and np.all(np.diff(sd.t) >= 0.0)
    for tk, vm, vp in impacts(3.0):
        at = np.nonzero(np.abs(sd.t - tk) < 1e-9)[0]
        assert len(at) == 2  # (t_k, before) and (t_k, after)
        np.testing.assert_allclose(sd["ball.v"][at, 0], [vm, vp], rtol=1e-9, atol=1e-12)
    assert sd.meta["superdense"] is True and tr.superdense() is not tr


def test_without_event_mode_the_diagram_sees_each_bounce_at_the_next_point(fmu):
    """The same FMU with Event Mode off locates its impacts inside doStep as well (its
    state at the communication points is the closed form), but the diagram learns of
    each one at the next communication point: no events, and the bounce counter's
    change is late by up to the macro step (0.474 s here, the third impact)."""
    h = 0.5
    on = Master(ball_diagram(fmu("bounce")), h, event_location=True).run(3.0)
    off = Master(ball_diagram(fmu("bounce"), event_mode=False), h,
                 event_location=True).run(3.0)
    assert off.events == [] and not off.meta.get("superdense")
    np.testing.assert_allclose(off["ball.h"], on["ball.h"], atol=1e-12)
    np.testing.assert_allclose(off["ball.v"], on["ball.v"], atol=1e-12)
    seen = [off.t[np.argmax(off["ball.bounces"][:, 0] >= k + 1)]
            for k in range(len(impacts(3.0)))]
    late = np.array(seen) - np.array([tk for tk, _, _ in impacts(3.0)])
    np.testing.assert_allclose(late, [math.ceil(tk / h) * h - tk for tk, _, _ in
                                      impacts(3.0)], atol=1e-12)
    assert np.all(late > 0) and 0.47 < late.max() < 0.475


def test_event_mode_without_event_location_is_handled_inside_the_step(fmu):
    """Event Mode without the master's event location: the block takes its events
    inside doStep, its inputs held; the diagram sees what it sees without Event Mode."""
    d = ball_diagram(fmu("bounce"))
    tr = Master(d, 0.5).run(3.0)
    ref = Master(ball_diagram(fmu("bounce"), event_mode=False), 0.5).run(3.0)
    assert tr.events == []
    np.testing.assert_allclose(tr["ball.v"], ref["ball.v"], atol=1e-12)
    assert d.blocks["ball"].event_times == pytest.approx([tk for tk, _, _ in impacts(3.0)],
                                                         abs=1e-12)


def stair_diagram(path, **kw):
    integ = ODEBlock("int", lambda t, x, u: u["u"], [0.0], inputs={"u": 1})
    d = Diagram([FMUBlock("stair", path, **kw), integ])
    d.connect("stair.y", "int.u")
    return d


def test_stair_steps_between_communication_points_reach_the_integrator_on_time(fmu):
    """y rises by 1 every 0.3 s; with a 0.5 s macro step most steps fall inside a step.
    With Event Mode the integral of y over 10 s is exact; without it each step reaches
    the integrator at the next communication point: the error is the sum of those
    delays, 6.7 here."""
    T, h, period = 10.0, 0.5, 0.3
    steps = [period * k for k in range(1, 100) if period * k <= T + 1e-12]
    exact = sum(T - tk for tk in steps)
    on = Master(stair_diagram(fmu("stair")), h, event_location=True).run(T)
    assert len(on.events) == len(steps) == 33
    np.testing.assert_allclose([e.t for e in on.events], steps, atol=1e-12)
    assert all(e.post["stair.y"][0] - e.pre["stair.y"][0] == 1.0 for e in on.events)
    assert on["int.y"][-1, 0] == pytest.approx(exact, abs=1e-9)
    off = Master(stair_diagram(fmu("stair"), event_mode=False), h,
                 event_location=True).run(T)
    delays = sum(math.ceil(tk / h - 1e-9) * h - tk for tk in steps)
    assert off["int.y"][-1, 0] - exact == pytest.approx(-delays, abs=1e-9)
    assert delays == pytest.approx(6.7, abs=1e-9)
    # on the grid (1.5 s, 3.0 s, ...) the step is an event at the end of a macro step
    grid = [e for e in on.events if abs(e.t / h - round(e.t / h)) < 1e-9]
    assert [round(e.t, 9) for e in grid] == [1.5, 3.0, 4.5, 6.0, 7.5, 9.0]


def watchers():
    """Two located automata on the ball: ``level`` switches where h crosses 0.2 (a
    crossing inside a piece, located by rollback), ``motion`` where v changes sign (at
    an impact the jump of v enables the guard: the automaton jumps in the instant)."""
    level = HybridAutomaton(
        "level", [Mode("above"), Mode("below")],
        [Edge("above", "below", guard=lambda t, x, u: 0.2 - u["h"][0], name="down"),
         Edge("below", "above", guard=lambda t, x, u: u["h"][0] - 0.2, name="up")],
        "above", inputs={"h": 1}, semantics="located", feedthrough=True)
    motion = HybridAutomaton(
        "motion", [Mode("falling"), Mode("rising")],
        [Edge("falling", "rising", guard=lambda t, x, u: u["v"][0], name="impact"),
         Edge("rising", "falling", guard=lambda t, x, u: -u["v"][0], name="apex")],
        "falling", inputs={"v": 1}, semantics="located", feedthrough=True)
    return level, motion


def test_located_automata_see_the_impacts_and_the_crossings_between_them(fmu):
    level, motion = watchers()
    d = Diagram([FMUBlock("ball", fmu("bounce")), level, motion])
    d.connect("ball.h", "level.h")
    d.connect("ball.v", "motion.v")
    # the guards are compared at the ends of each piece: a 0.1 s step keeps the two
    # crossings of h = 0.2 after the second impact (1.21 s, 1.40 s) in different steps
    tr = Master(d, 0.1, event_location=True).run(3.0)
    imp = impacts(3.0)
    # the impacts (the last leaves the ball at rest, v = 0: no jump) and the apexes
    got = {e: [j.t for j in tr.jumps if j.edge == e] for e in ("impact", "apex", "down",
                                                                "up")}
    np.testing.assert_allclose(got["impact"], [tk for tk, _, vp in imp if vp > 0],
                               atol=1e-12)
    np.testing.assert_allclose(got["apex"], [tk + vp / G for tk, _, vp in imp if vp > 0],
                               atol=1e-9)
    # h = 0.2: falling from 1 m, then up and down after the first two impacts only
    cross = [math.sqrt(2 * (H0 - 0.2) / G)]
    for tk, _, vp in imp[:2]:
        r = math.sqrt(vp ** 2 - 2 * G * 0.2)
        cross += [tk + (vp - r) / G, tk + (vp + r) / G]
    np.testing.assert_allclose(sorted(got["down"] + got["up"]), cross, atol=1e-9)
    assert [j.edge for j in sorted(tr.jumps, key=lambda j: j.t) if j.block == "level"] == \
        ["down", "up", "down", "up", "down"]


def test_events_survive_a_trace_file(fmu, tmp_path):
    tr = Master(ball_diagram(fmu("bounce")), 0.5, event_location=True).run(1.0)
    back = Trace.load_npz(tr.save_npz(tmp_path / "tr.npz"))
    assert [(e.t, e.blocks, e.rounds) for e in back.events] == \
        [(e.t, e.blocks, e.rounds) for e in tr.events]
    np.testing.assert_array_equal(back.events[0].post["ball.v"], tr.events[0].post["ball.v"])
    # a partial trace keeps the events up to its last sample's time
    assert len(tr.truncated(1).events) == 0 and len(tr.truncated(2).events) == 1


def test_event_mode_is_refused_where_the_fmu_has_none(fmu):
    with pytest.raises(ParameterError, match=r"`event_mode`: the FMU 'ball-fmi3.fmu' does "
                                             r"not declare hasEventMode"):
        FMUBlock("b", build_model("ball", 3, fmu("bounce").parent), event_mode=True)
    with pytest.raises(ParameterError, match=r"`event_mode`: .* this is FMI 2.0 co-sim"):
        FMUBlock("b", build_model("ball", 2, fmu("bounce").parent), event_mode=True)
    with pytest.raises(ParameterError, match=r"`early_return` = True needs `event_mode`"):
        FMUBlock("b", fmu("bounce"), event_mode=False, early_return=True)
    with pytest.raises(ParameterError, match=r"`event_mode` must be True, False or None; "
                                             r"got 'yes'"):
        FMUBlock("b", fmu("bounce"), event_mode="yes")
    # the default follows hasEventMode
    assert FMUBlock("b", fmu("bounce")).event_mode is True
    assert FMUBlock("b", build_model("ball", 3, fmu("bounce").parent)).event_mode is False


def test_a_state_from_elsewhere_is_refused(fmu):
    b = FMUBlock("b", fmu("bounce"))
    b.initialize(0.0)
    try:
        with pytest.raises(FMUError, match=r"set_state needs a state from get_state\(\)"):
            b.set_state(b"not a state")
        s = b.get_state()
        b.do_step(0.0, 0.3)
        b.set_state(s)
        b.output(0.0)
        assert b.y["h"][0] == 1.0 and b.step_reached() == 0.0
    finally:
        b.close()


class Looper(Block):
    """A pure-Python eventful block: asks for its event mode at 0.25 s; its superdense
    steps never settle when ``endless``."""

    event_mode, master_events = True, False

    def __init__(self, endless: bool):
        super().__init__("loop", outputs={"n": 1})
        self.endless, self.n, self.reached = endless, 0, 0.0

    def get_state(self):
        return self.n, self.reached

    def set_state(self, s):
        self.n, self.reached = s

    def output(self, t):
        self.y["n"] = np.array([float(self.n)])

    def do_step(self, t, h):
        self.reached = min(t + h, 0.25) if t < 0.25 else t + h

    def next_event_time(self):
        return 0.25 if self.n == 0 else math.inf

    def step_reached(self):
        return self.reached

    def wants_event(self, t):
        return self.n == 0 and abs(t - 0.25) < 1e-12

    def event_cause(self, t):
        return "loop: its time"

    def enter_event(self, t):
        pass

    def event_output(self, t):
        self.output(t)

    def event_update(self, t):
        self.n += 1
        return self.endless

    def exit_event(self, t):
        pass


def test_an_event_iteration_without_fixed_point_stops_the_run():
    tr = Master(Diagram([Looper(False)]), 0.5, event_location=True).run(1.0)
    assert [(e.t, e.causes, e.rounds) for e in tr.events] == [(0.25, ("loop: its time",), 1)]
    assert tr["loop.n"][:, 0].tolist() == [0.0, 1.0, 1.0]
    with pytest.raises(SimulationError, match=r"the event iteration at t = 0.25 s found no "
                                              r"fixed point after 100 rounds: 'loop' still "
                                              r"ask"):
        Master(Diagram([Looper(True)]), 0.5, event_location=True).run(1.0)


def test_an_eventful_block_with_a_period_is_refused_under_event_location():
    lp = Looper(False)
    lp.period = 1.0
    with pytest.raises(ParameterError, match=r"`event_location` ends the macro step at the "
                                             r"events of 'loop', which run in Event Mode with "
                                             r"a period"):
        Master(Diagram([lp]), 0.5, event_location=True)
