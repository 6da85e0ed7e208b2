"""The master: step and stop times, output shapes, Gauss-Seidel order, fixed inputs,
multirate timing, failures with partial traces, event location on another block's signal,
and what a located run leaves behind."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import (
    Block,
    Diagram,
    Gain,
    HybridAutomaton,
    Master,
    ParameterError,
    SimulationError,
    WiringError,
    ZenoError,
    simulate,
)
from hycosim.automaton.protocols import Located, Modal
from hycosim.studies.examples import thermostat

from tests.automaton.engine_blocks import Clock, chain, last_json


class Boom(Block):
    def __init__(self, name, t_fail):
        super().__init__(name, outputs={"out": 1})
        self.t_fail = t_fail

    def do_step(self, t, h):
        if t >= self.t_fail:
            raise FloatingPointError("deliberate failure")


def test_bad_step_and_stop_time():
    d = chain(1)
    with pytest.raises(ParameterError, match=r"`step` must be a positive number; got 0"):
        Master(d, 0.0)
    with pytest.raises(ParameterError, match=r"`step` must be a positive number; got -1"):
        Master(d, -1)
    with pytest.raises(ParameterError, match=r"`t_stop` must be a finite time after t0 = 1.0; "
                                             r"got 0.5"):
        Master(d, 0.1, t0=1.0).run(0.5)
    with pytest.raises(ParameterError, match=r"`scheme` must be one of"):
        Master(d, 0.1, scheme="gauss")
    with pytest.raises(ParameterError, match=r"`period` must be an integer multiple"):
        Master(Diagram([Clock("c", period=0.015)]), 0.01)


def test_output_of_wrong_shape_is_reported():
    class Bad(Block):
        def __init__(self):
            super().__init__("bad", outputs={"out": 2})

        def output(self, t):
            self.y["out"] = np.zeros(3)

    with pytest.raises(SimulationError, match=r"block 'bad' set output 'out' with shape \(3,\); "
                                              r"its port declares \(2,\)"):
        simulate(Diagram([Bad()]), 0.1, 1.0)


# -- master semantics ---------------------------------------------------------------------------
def test_gauss_seidel_chain_has_no_delay():
    tr = simulate(chain(3), 0.1, 0.5)
    assert np.all(tr["g2.out"] == 54.0)
    assert len(tr) == 6


def test_fixed_input_value():
    d = Diagram([Gain("g", 2.0, size=2)])
    d.set_input("g.in", [1.0, -1.0])
    assert np.all(simulate(d, 0.5, 1.0)["g.out"][-1] == [2.0, -2.0])
    with pytest.raises(WiringError, match=r"expected shape \(2,\), got \(3,\)"):
        d.set_input("g.in", [1, 2, 3])


def test_multirate_times_are_exact_over_a_million_steps():
    """1 ms and 10 ms blocks over 10^6 base steps: every time is t0 + k*h, never accumulated."""
    fast, slow = Clock("fast"), Clock("slow", period=0.01)
    t0, h, n = 0.1, 1e-3, 1_000_000
    tr = Master(Diagram([fast, slow]), h, t0=t0, record=[]).run(t0 + n * h)
    k = np.arange(n + 1)
    assert np.array_equal(tr.t, t0 + k * h)
    assert np.array_equal(np.array(fast.out_t), t0 + k * h)
    assert np.array_equal(np.array(fast.step_t), t0 + k[:-1] * h)
    ks = np.arange(0, n + 1, 10)
    assert np.array_equal(np.array(slow.out_t), t0 + ks * h)
    assert np.array_equal(np.array(slow.step_t), t0 + ks[:-1] * h)
    assert set(slow.step_h) == {10 * h}
    # Accumulating would have drifted: the exact grid differs from a running sum.
    acc = np.cumsum(np.full(n, h)) + t0
    assert np.max(np.abs(acc - (t0 + k[1:] * h))) > 0.0


def test_failure_keeps_partial_trace_and_says_where():
    d = Diagram([Clock("c"), Boom("boom", t_fail=0.5)])
    with pytest.raises(SimulationError, match=r"step 5 \(t = 0.5 s\) failed in block 'boom': "
                                              r"FloatingPointError: deliberate") as err:
        simulate(d, 0.1, 1.0)
    e = err.value
    assert e.block == "boom" and e.t == pytest.approx(0.5)
    assert len(e.trace) == 5 and np.allclose(e.trace["c.out"][:, 0], [0, .1, .2, .3, .4])
    assert isinstance(e.__cause__, FloatingPointError)



# -- the master's event location across blocks ---------------------------------------------------
def test_master_locates_guards_on_another_blocks_signal():
    """Room and thermostat as two blocks: with event location every switching time matches
    the analytic one; without it each switch waits for a communication point."""
    exact = thermostat.analytic_switches(120.0, 1.0)
    located = last_json("studies/examples/thermostat.py", "--separate")
    assert located["event_location"] and len(located["switch_times"]) == len(exact)
    assert np.max(np.abs(np.array(located["switch_times"]) - exact)) < 1e-8
    sampled = last_json("studies/examples/thermostat.py", "--separate", "--no-locate")
    first = sampled["switch_times"][0]
    assert 0.0 <= first - exact[0] < 0.01 and np.isclose(first / 0.01, round(first / 0.01))


def test_master_event_location_zeno_and_preconditions():
    with pytest.raises(ZenoError, match=r"thermostat"):
        Master(thermostat.build_separate(0.0), 0.01, event_location=True).run(10.0)
    with pytest.raises(ParameterError, match=r"`event_location` needs scheme='gauss-seidel'"):
        Master(thermostat.build_separate(1.0), 0.01, scheme="jacobi", event_location=True)

    class Opaque(Block):
        def __init__(self):
            super().__init__("opaque", outputs={"y": 1})

    d = thermostat.build_separate(1.0)
    d.add(Opaque())
    with pytest.raises(ParameterError, match=r"'opaque' can neither roll back"):
        Master(d, 0.01, event_location=True)


def _switch_times(master: Master, t_stop: float = 30.0) -> list[float]:
    return [j.t for j in master.run(t_stop).jumps]


def test_a_located_master_built_but_never_run_does_not_change_a_plain_run():
    d = thermostat.build_separate(1.0)
    plain = _switch_times(Master(d, 0.5))                  # guards at communication points
    Master(d, 0.5, event_location=True)                    # built, never run
    again = _switch_times(Master(d, 0.5))
    assert again == plain
    # and the plain run really is the sampled one: its jumps sit on the step grid
    assert all(abs(t / 0.5 - round(t / 0.5)) < 1e-12 for t in plain) and len(plain) >= 3


def test_after_a_located_run_a_plain_run_is_sampled_again_and_the_mark_is_gone():
    d = thermostat.build_separate(1.0)
    plain = _switch_times(Master(d, 0.5))
    located = _switch_times(Master(d, 0.5, event_location=True))
    exact = thermostat.analytic_switches(30.0, 1.0)
    np.testing.assert_allclose(located, exact[:len(located)], atol=1e-8)
    assert located != plain
    assert _switch_times(Master(d, 0.5)) == plain
    assert d.blocks["thermostat"].master_locates is False


def test_a_failing_located_run_also_clears_the_mark():
    d = thermostat.build_separate(1.0)
    m = Master(d, 0.5, event_location=True)
    room = d.blocks["room"]
    original = room.do_step

    def boom(t, h):
        if t >= 2.0:
            raise RuntimeError("the room failed")
        original(t, h)

    room.do_step = boom
    with pytest.raises(Exception, match="the room failed"):
        m.run(10.0)
    assert d.blocks["thermostat"].master_locates is False


def test_automata_satisfy_the_declared_protocols():
    ctrl = thermostat.build_separate(1.0).blocks["thermostat"]
    assert isinstance(ctrl, HybridAutomaton)
    assert isinstance(ctrl, Modal) and isinstance(ctrl, Located)
    assert not isinstance(thermostat.build_separate(1.0).blocks["room"], Modal)
