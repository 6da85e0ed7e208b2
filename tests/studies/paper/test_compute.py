"""The study's compute record: CPU per agent-step, and its CPU by phase (main-thread phases
by thread time, worker processes read from /proc)."""

from __future__ import annotations

import math
import os
import sys
import threading
import time

import pytest
from hycosim.studies.paper.compute import Phases, pids_cpu_s, record


def _spin(seconds: float) -> None:
    t = time.thread_time()
    while time.thread_time() - t < seconds:
        pass


def test_a_phase_counts_its_own_threads_cpu_and_not_another_threads():
    phases = Phases()
    other = threading.Thread(target=_spin, args=(0.2,))
    with phases("here"):
        other.start()
        _spin(0.05)
        other.join()  # (waiting costs this thread nothing)
    got = phases.record()["here"]
    assert 0.05 <= got < 0.2  # the other thread's 0.2 s are not this phase's
    phases.add("here", 1.0)
    phases.add("workers", 2.5)
    assert phases.record() == {"here": round(got + 1.0, 1), "workers": 2.5}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_pids_cpu_reads_a_processs_cpu_and_zero_for_one_gone():
    _spin(0.05)
    own = pids_cpu_s([os.getpid()])
    assert own >= time.process_time() - 0.05  # (clock ticks of 10 ms)
    assert pids_cpu_s([2 ** 22 + 12345]) == 0.0  # above pid_max: no such process


def test_the_record_gives_cpu_per_agent_step_and_the_phases():
    rec = record(12.0, 6_000_000, 30.0, "every process", {"sweeps": 10.0})
    assert rec["cpu_us_per_agent_step"] == 2.0
    assert rec["phases_cpu_s"] == {"sweeps": 10.0}
    assert rec["agent_steps"] == 6_000_000 and rec["wall_s"] == 30.0
    assert math.isnan(record(1.0, 0, 1.0, "nothing")["cpu_us_per_agent_step"])
    assert "phases_cpu_s" not in record(1.0, 10, 1.0, "no phases")
