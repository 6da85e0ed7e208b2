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
from pathlib import Path

__all__ = ["agent_steps", "cpu_seconds", "record", "study_record"]


def _live_children_s() -> float:
    """CPU seconds of this process's running multiprocessing children and of the children
    they have waited for (Linux: ``/proc/<pid>/stat``; elsewhere 0)."""
    import multiprocessing

    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    total = 0.0
    for p in multiprocessing.active_children():
        try:
            stat = Path(f"/proc/{p.pid}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        total += sum(int(v) for v in fields[11:15]) / tick  # utime stime cutime cstime
    return total


def cpu_seconds() -> float:
    """CPU seconds (user and system) of this process since it started, of its children
    that have ended, and of those still running (Linux)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    done = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + done.ru_utime + done.ru_stime + _live_children_s()


def _steps(duration: float, dt: float) -> int:
    return max(round(duration / dt), 1)


def agent_steps(rows: list[dict], envelope: dict | None, fault_budget: str | None,
                sets: dict | None = None, duration: float | None = None) -> int:
    """The agent-steps the study simulated: each formation run of the table (its
    scenario's agents and steps) and each run of the fault envelope (its points, seeds
    and flight). The NMPC's single-agent iterations are left out."""
    from hycosim.studies.scenario import load_scenario

    from .runs import base_overrides

    memo: dict[str, int] = {}
    over = base_overrides(duration, sets)
    total = 0
    for r in rows:
        scen = r.get("scenario", "")
        if r.get("source") not in ("sweep", "detail") or r.get("arch") == "nmpc" or not scen:
            continue  # (the NMPC's rows: single-agent iterations, not a formation)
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


def record(cpu_s: float, steps: int, wall_s: float, what: str) -> dict:
    """The compute entry of a study's provenance."""
    return {"cpu_s": round(cpu_s, 1), "wall_s": round(wall_s, 1), "agent_steps": int(steps),
            "cpu_us_per_agent_step": round(1e6 * cpu_s / steps, 3) if steps else math.nan,
            "cpus": os.cpu_count(), "load_average": [round(v, 2) for v in os.getloadavg()]
            if hasattr(os, "getloadavg") else None, "what": what,
            "measured_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def study_record(rows: list[dict], envelope: dict | None, fault: str | None,
                 sets: dict | None, duration: float | None, wall_s: float,
                 what: str = "every process of the study up to its report") -> dict:
    """The study's compute entry: the CPU of :func:`cpu_seconds` now over the agent-steps
    of :func:`agent_steps`."""
    return record(cpu_seconds(), agent_steps(rows, envelope, fault, sets, duration), wall_s,
                  what)
