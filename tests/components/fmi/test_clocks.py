"""FMI 3.0 Clocks in co-simulation (Event Mode): the FMU ``clocks`` with a periodic
(0.25 s from 0.1 s), a countdown (k-th interval 0.3 k s) and a triggered input Clock and
a triggered output Clock (every 4th periodic tick); tick counts over 10 s against the
schedule, one FMU's output Clock ticking another's input Clock with a clocked value
between them, and a hybrid automaton's jumps ticking an input Clock."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import Diagram, Edge, HybridAutomaton, Master, Mode, ODEBlock
from hycosim.automaton.exceptions import FMUError, ParameterError, WiringError
from hycosim.components.fmi import FMUBlock
from hycosim.fmus.build import build_model

T = 10.0
PERIODIC = [0.1 + 0.25 * k for k in range(40)]               # up to 9.85 s
COUNTDOWN = list(np.cumsum([0.3 * k for k in range(1, 8)]))  # 0.3, 0.9, ..., 8.4 s
OUT = PERIODIC[3::4]                                          # every 4th periodic tick


@pytest.fixture(scope="module")
def clocks(tmp_path_factory):
    return build_model("clocks", 3, tmp_path_factory.mktemp("clock_fmus"))


def test_tick_counts_over_ten_seconds_match_the_schedule(clocks):
    a = FMUBlock("a", clocks)
    assert (a.clock_inputs, a.clock_outputs) == ({"trigger"}, {"out"})
    assert a.non_signals == ["countdown", "periodic"]  # time-based: activated by the block
    tr = Master(Diagram([a]), 0.5, event_location=True).run(T)
    assert {n: len(v) for n, v in a.clock_ticks.items()} == \
        {"periodic": 40, "countdown": 7, "trigger": 0, "out": 10}
    np.testing.assert_allclose(a.clock_ticks["periodic"], PERIODIC, atol=1e-12)
    np.testing.assert_allclose(a.clock_ticks["countdown"], COUNTDOWN, atol=1e-12)
    np.testing.assert_allclose(a.clock_ticks["out"], OUT, atol=1e-12)
    # the FMU's own counters: its model partitions ran at those ticks
    last = {k: tr[k][-1, 0] for k in ("a.n_periodic", "a.n_countdown", "a.n_out", "a.out",
                                       "a.y", "a.t_countdown")}
    assert last == {"a.n_periodic": 40, "a.n_countdown": 7, "a.n_out": 10, "a.out": 10,
                    "a.y": 40, "a.t_countdown": pytest.approx(8.4, abs=1e-12)}
    # every tick is an instant of its own (none coincide here), between the points
    assert len(tr.events) == 47
    np.testing.assert_allclose(sorted(e.t for e in tr.events), sorted(PERIODIC + COUNTDOWN),
                               atol=1e-12)


def test_the_block_keeps_the_schedule_when_it_handles_its_events_itself(clocks):
    """Without the master's event location the block activates its time-based Clocks
    inside its own step, at the same times."""
    a = FMUBlock("a", clocks)
    tr = Master(Diagram([a]), 0.5).run(T)
    assert tr.events == []
    np.testing.assert_allclose(a.clock_ticks["periodic"], PERIODIC, atol=1e-12)
    np.testing.assert_allclose(a.clock_ticks["countdown"], COUNTDOWN, atol=1e-12)
    assert tr["a.n_out"][-1, 0] == 10 and tr["a.out"][-1, 0] == 10


def test_an_output_clock_ticks_another_fmus_input_clock_with_its_clocked_value(clocks):
    """a.out -> b.trigger and the clocked a.y -> b.u: b's trigger ticks in the instants
    of a's output Clock, and b receives u only there (the FMU refuses a clocked variable
    set while its Clock is inactive, so the run itself shows it): b.last_u changes at
    those instants only, to a.y's value there (4, 8, ..., 40)."""
    a, b = FMUBlock("a", clocks), FMUBlock("b", clocks)
    d = Diagram([a, b])
    d.connect("a.out", "b.trigger")
    d.connect("a.y", "b.u")
    tr = Master(d, 0.5, event_location=True).run(T)
    np.testing.assert_allclose(b.clock_ticks["trigger"], OUT, atol=1e-12)
    assert tr["b.n_trigger"][-1, 0] == 10
    ticked = [e for e in tr.events if e.post["b.last_u"][0] != e.pre["b.last_u"][0]]
    np.testing.assert_allclose([e.t for e in ticked], OUT, atol=1e-12)
    assert [e.post["b.last_u"][0] for e in ticked] == [4.0 * k for k in range(1, 11)]
    assert all(e.post["b.last_u"][0] == e.post["a.y"][0] for e in ticked)
    assert all("b: clock trigger" in e.causes or "b: clock periodic" in e.causes[1]
               for e in ticked)
    # between the instants it holds: the samples at the communication points show the
    # value of the last tick before each
    sd = tr.superdense()
    lu = sd["b.last_u"][:, 0]
    changes = sd.t[1:][np.diff(lu) != 0]
    np.testing.assert_allclose(changes, OUT, atol=1e-12)
    # b's own Clocks keep their schedule meanwhile
    np.testing.assert_allclose(b.clock_ticks["periodic"], PERIODIC, atol=1e-12)


def test_the_fmu_refuses_a_clocked_input_set_between_ticks(clocks):
    b = FMUBlock("b", clocks)
    b.initialize(0.0)
    try:
        with pytest.raises(FMUError, match=r"u is a clocked variable and its Clock is not "
                                           r"active"):
            b.set_value("u", 1.0)
    finally:
        b.close()


def sawtooth():
    """A located automaton whose jumps the master locates at 0.7 k s (its guard reads a
    clock block): its clock output ``tick`` ticks at every jump."""
    guard = lambda t, x, u: u["t"][0] - x[0]  # noqa: E731
    step = lambda t, x, u: x + 0.7  # noqa: E731
    return HybridAutomaton("saw", [Mode("a"), Mode("b")],
                           [Edge("a", "b", guard=guard, reset=step),
                            Edge("b", "a", guard=guard, reset=step)],
                           "a", x0=[0.7], inputs={"t": 1}, outputs={}, semantics="located",
                           feedthrough=True, ticks={"tick": None})


def test_a_clock_driven_by_a_hybrid_automatons_jumps_ticks_at_the_jump_times(clocks):
    c = FMUBlock("c", clocks)
    d = Diagram([ODEBlock("clock", lambda t, x, u: np.ones(1), [0.0]), sawtooth(), c])
    d.connect("clock.y", "saw.t")
    d.connect("saw.tick", "c.trigger")
    tr = Master(d, 0.5, event_location=True).run(T)
    jumps = [j.t for j in tr.jumps]
    assert len(jumps) == 14 and c.clock_ticks["trigger"] == jumps
    np.testing.assert_allclose(jumps, [0.7 * k for k in range(1, 15)], atol=1e-9)
    assert tr["c.n_trigger"][-1, 0] == 14 and tr["saw.tick"][-1, 0] == 14
    # the FMU's time-based Clocks are undisturbed by the rollbacks of the bracketing
    np.testing.assert_allclose(c.clock_ticks["periodic"], PERIODIC, atol=1e-12)


def test_ticks_count_only_the_named_edges_and_recount_after_a_rollback():
    saw = HybridAutomaton("saw", [Mode("a"), Mode("b")],
                          [Edge("a", "b", guard=lambda t, x, u: u["t"][0] - x[0],
                                reset=lambda t, x, u: x + 0.7, name="up"),
                           Edge("b", "a", guard=lambda t, x, u: u["t"][0] - x[0],
                                reset=lambda t, x, u: x + 0.7, name="down")],
                          "a", x0=[0.7], inputs={"t": 1}, outputs={}, semantics="located",
                          feedthrough=True, ticks={"ups": ["up"], "all": None})
    d = Diagram([ODEBlock("clock", lambda t, x, u: np.ones(1), [0.0]), saw])
    d.connect("clock.y", "saw.t")
    tr = Master(d, 0.5, event_location=True).run(3.0)
    assert (tr["saw.ups"][-1, 0], tr["saw.all"][-1, 0]) == (2.0, 4.0)
    # by hand (jumps in output, no master): one jump, a state, two more, back, two more
    saw.initialize(0.0)

    def at(t):
        saw.u["t"] = np.array([t])
        saw.output(t)
        return saw.y["ups"][0], saw.y["all"][0]

    assert at(1.0) == (1.0, 1.0)
    s = saw.get_state()
    assert at(2.2) == (2.0, 3.0)
    saw.set_state(s)
    assert at(1.0) == (1.0, 1.0)
    assert at(2.2) == (2.0, 3.0)


def test_clock_ports_connect_only_to_clock_ports(clocks):
    a, b = FMUBlock("a", clocks), FMUBlock("b", clocks)
    d = Diagram([a, b])
    with pytest.raises(WiringError, match=r"a\.out -> b\.u: a clock output connects only to "
                                          r"a clock input; b\.u is a value input"):
        d.connect("a.out", "b.u")
    with pytest.raises(WiringError, match=r"a\.y -> b\.trigger: a value output connects to a "
                                          r"value input; b\.trigger is a clock input"):
        d.connect("a.y", "b.trigger")
    with pytest.raises(WiringError, match=r"clock ports carry ticks, not values, and no "
                                          r"transform"):
        d.connect("a.out", "b.trigger", transform=lambda v: 2 * v)


def test_clock_errors_are_named(clocks):
    off = FMUBlock("a", clocks, event_mode=False)
    assert off.clock_inputs == frozenset() and "u" not in off.inputs
    assert off.non_signals == ["countdown", "out", "periodic", "trigger", "u", "y"]
    with pytest.raises(ParameterError, match=r"`inputs`: port 'v' maps the clocked variable "
                                             r"'u'; clocked variables are exchanged at their "
                                             r"Clocks' ticks, in Event Mode"):
        FMUBlock("a", clocks, event_mode=False, inputs={"v": "u"})
    with pytest.raises(ParameterError, match=r"`outputs`: the port name 'out' is the FMU's "
                                             r"Clock 'out', a port of its own"):
        FMUBlock("a", clocks, outputs={"out": "n_out"})
    with pytest.raises(ParameterError, match=r"`ticks`: port 'tick' names the edge 'upp', "
                                             r"which the automaton does not have"):
        HybridAutomaton("s", [Mode("a")], [Edge("a", "a", name="up", dwell=1.0)], "a",
                        ticks={"tick": ["upp"]})
    with pytest.raises(ParameterError, match=r"`ticks`: the clock output 'x' is also an "
                                             r"output port"):
        HybridAutomaton("s", [Mode("a")], [], "a", x0=[0.0], ticks={"x": None})
