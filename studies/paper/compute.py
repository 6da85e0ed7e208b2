"""What the study cost: the CPU of all its processes per agent-step simulated, for its
provenance (``provenance.json``, the report's provenance section).

CPU time, not wall time: it is what the study costs however busy a shared machine is.
:func:`cpu_seconds` counts this process, its finished children (the sweeps' pools) and,
on Linux, the children still running (the side pools for the fault envelope and the
figures); :func:`agent_steps` counts every simulated agent-step of the runs of the table
and of the fault envelope.
"""

from __future__ import annotations

import math
import os
import resource
import time

from hycosim.studies.sweep.pool import pids_cpu_s, pool_pids

__all__ = ["Phases", "agent_steps", "cpu_seconds", "pids_cpu_s", "pool_pids", "record",
           "study_record"]


def _live_children_s() -> float:
    """CPU seconds of this process's running multiprocessing children and of the children
    they have waited for (Linux: ``/proc/<pid>/stat``; elsewhere 0)."""
    import multiprocessing

    return pids_cpu_s(p.pid for p in multiprocessing.active_children())


class Phases:
    """The study's CPU seconds by phase, for its compute record: each main-thread phase
    measured with :func:`time.thread_time` (``with phases("name"): ...``), each pool's
    worker processes read from ``/proc`` before the pool ends (:meth:`add`). Thread-safe."""

    def __init__(self) -> None:
        import threading

        self._lock = threading.Lock()
        self.cpu_s: dict[str, float] = {}

    def add(self, name: str, cpu_s: float) -> None:
        with self._lock:
            self.cpu_s[name] = self.cpu_s.get(name, 0.0) + cpu_s

    def __call__(self, name: str):
        import contextlib

        @contextlib.contextmanager
        def timed():
            t = time.thread_time()
            try:
                yield
            finally:
                self.add(name, time.thread_time() - t)

        return timed()

    def record(self) -> dict[str, float]:
        with self._lock:
            return {k: round(v, 1) for k, v in self.cpu_s.items()}


def cpu_seconds() -> float:
    """CPU seconds (user and system) of this process since it started, of its children
    that have ended, and of those still running (Linux)."""
    # the running children first: multiprocessing.active_children() joins the ended ones,
    # whose CPU then lands in RUSAGE_CHILDREN (read the other way round, it was in neither)
    live = _live_children_s()
    own = resource.getrusage(resource.RUSAGE_SELF)
    done = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + done.ru_utime + done.ru_stime + live


def _steps(duration: float, dt: float) -> int:
    return max(round(duration / dt), 1)


def agent_steps(rows: list[dict], envelope: dict | None, fault_budget: str | None,
                sets: dict | None = None, duration: float | None = None) -> int:
    """The agent-steps the study simulated: each formation run of the table (its
    scenario's agents and steps) and each run of the fault envelope (its points, seeds
    and flight). The single-agent iterations of Fig. 4's NMPC are left out (the NMPC's
    formation runs are counted)."""
    from hycosim.studies.scenario import load_scenario

    from .runs import base_overrides

    memo: dict[str, int] = {}
    over = base_overrides(duration, sets)
    total = 0
    for r in rows:
        scen = r.get("scenario", "")
        if r.get("source") not in ("sweep", "detail") or r.get("run") == "nmpc" or not scen:
            continue  # (Fig. 4's NMPC rows: single-agent iterations, not a formation)
        if scen not in memo:
            sc = load_scenario(scen, over)
            memo[scen] = _steps(sc.duration, sc.dt) * sc.formation.agents
        total += memo[scen]
    if envelope and fault_budget:
        from .fault import BUDGETS, fault_scenario

        sc = fault_scenario(0.8, 0, after=BUDGETS[fault_budget]["after"], noise=False,
                            sets=sets)
        per_run = _steps(sc.duration, sc.dt) * sc.formation.agents
        points = sum(len(e.get("points", ())) for e in envelope.get("envelopes", ()))
        total += points * int(envelope.get("seeds", 0)) * per_run
    return total


def record(cpu_s: float, steps: int, wall_s: float, what: str,
           phases: dict | None = None) -> dict:
    """The compute entry of a study's provenance (``phases``: CPU seconds by phase,
    :class:`Phases`)."""
    extra = {} if phases is None else {"phases_cpu_s": phases}
    return {"cpu_s": round(cpu_s, 1), "wall_s": round(wall_s, 1), "agent_steps": int(steps),
            "cpu_us_per_agent_step": round(1e6 * cpu_s / steps, 3) if steps else math.nan,
            "cpus": os.cpu_count(), "load_average": [round(v, 2) for v in os.getloadavg()]
            if hasattr(os, "getloadavg") else None, "what": what,
            "measured_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **extra}


def study_record(rows: list[dict], envelope: dict | None, fault: str | None,
                 sets: dict | None, duration: float | None, wall_s: float, base: float = 0.0,
                 what: str = "every process of the study up to its report",
                 phases: dict | None = None) -> dict:
    """The study's compute entry: the CPU of :func:`cpu_seconds` now, less ``base`` (its
    value where the study began), over the agent-steps of :func:`agent_steps`
    (``phases``: its CPU by phase, :class:`Phases`)."""
    return record(cpu_seconds() - base, agent_steps(rows, envelope, fault, sets, duration),
                  wall_s, what, phases)
