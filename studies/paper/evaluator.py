"""The evaluations of the frontier searches and attacks (``study tune``, ``study
challenge``): tunings of one scenario run on seeds through the sweep's batch runner, as
fleets of tuning groups, on a local pool or Dask (:class:`Evaluator`)."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor

__all__ = ["FLEET_AGENTS", "Evaluator", "fleet_size"]

#: The most agents in one fleet of tuning groups (the study's own
#: :data:`studies.paper.runs.FLEET_AGENTS`): per agent-step a fleet of a few hundred agents
#: costs a fraction of one tuning's 16.
FLEET_AGENTS = 512


def fleet_size(tunings: int, agents: int, seeds: int, workers: int,
               most: int = FLEET_AGENTS) -> int:
    """The agents per fleet that split ``tunings`` (each ``seeds`` copies of ``agents``
    agents) into as few fleets of tuning groups as keep every one of ``workers`` busy: a
    worker's share of the tunings in one fleet, at most ``most`` agents (at least one
    tuning's)."""
    per = max(1, math.ceil(tunings / max(1, workers)))  # tunings per fleet
    one = max(1, agents * seeds)
    return max(one, min(per * one, most))


class Evaluator:
    """Runs tunings of one scenario on seeds through the sweep's batch runner: a local
    pool of ``workers`` processes (kept until :meth:`close`) or a Dask client.

    Calling it with a list of tunings (scenario overrides) returns, per tuning, ``{seed:
    (RMS torque rate, RMS attitude error after the onset)}`` averaged over the agents, or
    None where a run failed; :attr:`failures` keeps every failed tuning with its cause.

    A call's tunings run as fleets of tuning groups (:func:`studies.sweep.execute.batches`
    with ``fleet``, :func:`studies.sweep.execute.run_batch`: each run equal to its own), as
    few as keep every worker busy (:func:`fleet_size`, at most ``fleet`` agents each); a
    fleet that fails runs its tunings one by one, so a failure stays its tuning's.
    ``fleet=None``: each tuning's seeds as one fleet of its own.
    """

    def __init__(self, workers: int | None = None, dask: str | None = None,
                 fleet: int | None = FLEET_AGENTS):
        self.failures: list[dict] = []
        self.evaluations = 0
        self.cpu_s = 0.0
        self._dask, self._workers = dask, workers or os.cpu_count() or 1
        self._fleet = fleet
        self._pool = None
        if not dask:
            from hycosim.studies.sweep.pool import worker_init

            self._pool = ProcessPoolExecutor(max_workers=self._workers,
                                             initializer=worker_init)

    def _batches(self, tasks: list[dict], tunings: int, seeds: int) -> list[list[dict]]:
        """The call's tasks as the batches the pool runs."""
        from hycosim.studies.scenario import load_scenario
        from hycosim.studies.sweep.execute import batches

        if self._fleet is None or tunings < 2:
            return batches(tasks, seeds)
        try:
            agents = load_scenario(tasks[0]["base"], tasks[0]["overrides"]).formation.agents
        except Exception:  # noqa: BLE001 - it fails as its own run, and says why
            return batches(tasks, seeds)
        return batches(tasks, seeds, fleet=fleet_size(tunings, agents, seeds, self._workers,
                                                      self._fleet))

    def __call__(self, scenario: str, sets: dict, tunings: list[dict], seeds: Sequence[int],
                 kind: str) -> list[dict[int, tuple[float, float]] | None]:
        from hycosim.studies.sweep.execute import dask_pool, run_batch

        tasks = [{"key": f"{i}:{s}", "case": i, "seed": s, "base": scenario,
                  "overrides": {**sets, "controller.kind": kind, **t, "seed": s},
                  "values": {}} for i, t in enumerate(tunings) for s in seeds]
        if not tasks:
            return []
        groups = self._batches(tasks, len(tunings), len(seeds))
        if self._pool is None:  # Dask: the sweep's own connection, checks and failure rows
            assert self._dask is not None
            with dask_pool(groups, self._dask, self._workers) as done:
                got_rows = [r for got in done for r in got]
        else:
            got_rows = [r for got in self._pool.map(run_batch, groups) for r in got]
        by_case: dict[int, list[dict]] = {}
        for r in got_rows:
            by_case.setdefault(r["case"], []).append(r)
        rows = [sorted(by_case[i], key=lambda r: list(seeds).index(r["seed"]))
                for i in range(len(tunings))]
        out: list[dict[int, tuple[float, float]] | None] = []
        for tuning, got in zip(tunings, rows, strict=True):
            self.evaluations += 1
            self.cpu_s += sum(r.get("cpu_time_s", 0.0) for r in got)
            # a tuning that loses control on a seed is no frontier candidate
            bad = [r for r in got if r.get("status") in ("failed", "lost-control")]
            if bad:
                self.failures.append({"scenario": scenario, "kind": kind, "tuning": tuning,
                                      "seed": bad[0]["seed"],
                                      "error": bad[0].get("error") or
                                      ("lost control" if bad[0]["status"] == "lost-control"
                                       else "")})
                out.append(None)
                continue
            out.append({r["seed"]: (_agents_mean(r, "rms_torque_rate_Nm_per_s"),
                                    _agents_mean(r, "rms_attitude_error_after_onset_rad"))
                        for r in got})
        return out

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)


def _agents_mean(row: dict, name: str) -> float:
    vals = [v for k, v in row.items() if k.startswith(f"{name}[")]
    return float(sum(vals) / len(vals)) if vals else math.nan
