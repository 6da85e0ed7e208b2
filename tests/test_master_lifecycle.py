"""The master leaves blocks as it found them: what a Master sets on a block lives for its run
only, so constructing (or running) one Master does not change a later run of the same diagram
by another."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import HybridAutomaton, Master
from hycosim.automaton.protocols import Located, Modal
from hycosim.studies.examples import thermostat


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
