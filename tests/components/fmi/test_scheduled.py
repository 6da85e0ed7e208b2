"""FMI 3.0 Scheduled Execution: the ``clocks`` FMU's model partitions activated by
:class:`FMUScheduledBlock` at their input Clocks' ticks in time and priority order, the
same tick counts as in co-simulation, clocked values at the activations, an output
Clock reported through the clock-update callback."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import Diagram, Master
from hycosim.automaton.block import Block
from hycosim.automaton.exceptions import FMUError
from hycosim.components.fmi import FMUBlock, FMUScheduledBlock
from hycosim.fmus.build import build_model

T = 10.0
PERIODIC = [0.1 + 0.25 * k for k in range(40)]
COUNTDOWN = list(np.cumsum([0.3 * k for k in range(1, 8)]))
OUT = PERIODIC[3::4]


@pytest.fixture(scope="module")
def clocks(tmp_path_factory):
    return build_model("clocks", 3, tmp_path_factory.mktemp("se_fmus"))


class Ticker(Block):
    """A clock output that ticks every ``every`` seconds (at the communication points),
    with a value ``v`` = 10 x its ticks."""

    clock_outputs = frozenset({"tick"})

    def __init__(self, every: float):
        super().__init__("tk", outputs={"tick": 1, "v": 1})
        self.every = every

    def output(self, t):
        k = float(np.floor(t / self.every + 1e-9))
        self.y["tick"], self.y["v"] = np.array([k]), np.array([10.0 * k])


def test_scheduled_tick_counts_over_ten_seconds_match_the_schedule_and_cosimulation(clocks):
    s = FMUScheduledBlock("s", clocks)
    assert (s.clock_inputs, s.clock_outputs) == ({"trigger"}, {"out"})
    tr = Master(Diagram([s]), 0.5).run(T)
    assert {n: len(v) for n, v in s.clock_ticks.items()} == \
        {"periodic": 40, "countdown": 7, "trigger": 0, "out": 10}
    np.testing.assert_allclose(s.clock_ticks["periodic"], PERIODIC, atol=1e-12)
    np.testing.assert_allclose(s.clock_ticks["countdown"], COUNTDOWN, atol=1e-12)
    np.testing.assert_allclose(s.clock_ticks["out"], OUT, atol=1e-12)
    assert {k: tr[k][-1, 0] for k in ("s.n_periodic", "s.n_countdown", "s.n_out", "s.out",
                                       "s.y")} == \
        {"s.n_periodic": 40, "s.n_countdown": 7, "s.n_out": 10, "s.out": 10, "s.y": 40}
    # the FMU was given the activation times: its last countdown tick at 8.4 s
    assert tr["s.t_countdown"][-1, 0] == pytest.approx(8.4, abs=1e-12)
    assert [t for t, _ in s.activations] == sorted(PERIODIC + COUNTDOWN)
    # the same FMU in co-simulation (Event Mode, the master's event location)
    c = FMUBlock("c", clocks)
    Master(Diagram([c]), 0.5, event_location=True).run(T)
    for n in ("periodic", "countdown", "out"):
        np.testing.assert_allclose(c.clock_ticks[n], s.clock_ticks[n], atol=1e-12)


def test_ticks_at_one_time_run_in_priority_order(clocks):
    """With countdown_step = 0.5 the countdown Clock (priority 1) ticks at 0.5, 1.5, 3.0,
    5.0 and 7.5 s, where the ticker ticks the triggered Clock (priority 2): countdown
    runs first. The FMU's ``last`` at the next communication point names the trigger."""
    s = FMUScheduledBlock("s", clocks, parameters={"countdown_step": 0.5})
    d = Diagram([Ticker(0.5), s])
    d.connect("tk.tick", "s.trigger")
    d.connect("tk.v", "s.u")
    tr = Master(d, 0.05).run(T)
    together = [0.5, 1.5, 3.0, 5.0, 7.5]
    for t in together:
        at = [c for tk, c in s.activations if abs(tk - t) < 1e-9]
        assert at == ["countdown", "trigger"], (t, at)
        k = int(round(t / 0.05)) + 1
        assert tr["s.last"][k, 0] == 3  # the trigger's value reference ran last
    np.testing.assert_allclose(s.clock_ticks["countdown"], together, atol=1e-9)
    # the clocked input u reached the trigger's partition at each activation
    assert len(s.clock_ticks["trigger"]) == 19 and tr["s.n_trigger"][-1, 0] == 19
    k = int(round(9.5 / 0.05)) + 1
    assert tr["s.last_u"][k, 0] == 190.0


def test_a_scheduled_output_clock_ticks_a_cosimulation_fmu(clocks):
    """The SE FMU's output Clock, reported through the clock-update callback, triggers a
    co-simulation FMU's input Clock at the next communication point (the last one, at
    9.85 s, at 10 s: the run goes on to 10.5 s to take it)."""
    s, b = FMUScheduledBlock("s", clocks), FMUBlock("b", clocks)
    d = Diagram([s, b])
    d.connect("s.out", "b.trigger")
    d.connect("s.y", "b.u")
    tr = Master(d, 0.5).run(T + 0.5)
    assert tr["b.n_trigger"][-1, 0] == 10 and tr["b.last_u"][-1, 0] == 40.0
    np.testing.assert_allclose(b.clock_ticks["trigger"], np.ceil(np.array(OUT) / 0.5) * 0.5,
                               atol=1e-12)


def test_a_scheduled_block_rolls_back(clocks):
    s = FMUScheduledBlock("s", clocks)
    s.initialize(0.0)
    try:
        s.do_step(0.0, 1.0)
        state = s.get_state()
        s.do_step(1.0, 1.0)
        s.output(2.0)
        after = (s.y["n_periodic"][0], list(s.activations))
        s.set_state(state)
        s.output(1.0)
        assert s.y["n_periodic"][0] == 4 and len(s.activations) == 6
        s.do_step(1.0, 1.0)
        s.output(2.0)
        assert (s.y["n_periodic"][0], list(s.activations)) == after
    finally:
        s.close()


def test_an_fmu_without_scheduled_execution_is_refused(tmp_path_factory):
    p = build_model("stair", 3, tmp_path_factory.mktemp("se_none"))
    with pytest.raises(FMUError, match=r"does not provide scheduled execution; it provides "
                                       r"co-simulation \(use FMUBlock\)\.$"):
        FMUScheduledBlock("s", p)
