"""``hycosim study tune``: every architecture's frontier in every regime by search, on
training seeds, stored as data that ``hycosim study paper`` evaluates on held-out seeds.

Per regime and architecture the search (:func:`studies.paper.search.search`) runs on
:data:`TRAIN_SEEDS` (disjoint from the study's :data:`studies.paper.plan.SEEDS`, which
are held out for the report), starting from the scenario's own tuning; its frontier is
then challenged (:func:`studies.paper.search.certify`) and stored, thinned to
:data:`KEEP` points spread along it, with the search's hypervolume history, its
evaluations and failures and the certificate's outcome, in ``tunings.toml``
(:func:`write_tunings`; the shipped copy is ``studies/paper/tunings.toml``, read by
:func:`load_tunings`). Evaluations run through the sweep's own batch runner
(:func:`studies.sweep.execute.run_batch`: a tuning's seeds as one fleet), on a local pool
of worker processes kept for the whole search, or on Dask.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from hycosim.automaton.exceptions import ParameterError
from hycosim.studies.controllers import Knob

from . import plan
from .search import SearchResult, certify, search, thin

__all__ = ["BUDGETS", "KEEP", "LAW_LEVELS", "STORED", "TRAIN_SEEDS", "Evaluator", "knobs",
           "load_tunings", "searched", "tune", "write_tunings"]

#: Seeds the search runs on; the study reports on plan.SEEDS only (held out).
TRAIN_SEEDS = tuple(range(101, 105))
#: Frontier points stored per architecture and regime (spread along the frontier).
KEEP = 8
#: The stored tunings the study evaluates.
STORED = Path(__file__).with_name("tunings.toml")
#: Search budgets: evaluations per architecture and regime (``base`` plus ``per_knob``
#: for each of its knobs, at most ``cap``; a switching law other than the paper's at most
#: ``law_cap``), the batch, the certificate's anchors and sampler proposals.
BUDGETS = {"full": {"base": 60, "per_knob": 20, "cap": 240, "law_cap": 120, "batch": 12,
                    "anchors": 3, "proposals": 8},
           "quick": {"base": 24, "per_knob": 0, "cap": 24, "law_cap": 24, "batch": 12,
                     "anchors": 2, "proposals": 0}}

#: The switching laws searched beside the hybrid: its space with the law's level in place
#: of the error guard's eps (the random law is the null: matched, not searched).
LAW_LEVELS = {"sw_constraint": Knob("controller.hybrid.switch_level", 0.05, 0.95),
              "sw_disturbance": Knob("controller.hybrid.switch_level", 0.02, 1.0, log=True)}


def knobs(arch: str) -> tuple[Knob, ...]:
    """``arch``'s search space: the registry's (:func:`studies.controllers.space`: every
    weight apart, horizons, gains; the hybrid's two controllers and its guard jointly) or
    a switching law's (:data:`LAW_LEVELS`)."""
    from hycosim.studies.controllers import space

    if arch in LAW_LEVELS:
        return tuple(k for k in space("hybrid") if k.key != "controller.hybrid.eps") \
            + (LAW_LEVELS[arch],)
    return space(arch)


def searched() -> list[str]:
    """The architectures the study searches: every registered one, and the laws."""
    from hycosim.studies.controllers import kinds

    return [*kinds(), *LAW_LEVELS]


class Evaluator:
    """Runs tunings of one scenario on seeds through the sweep's batch runner: a local
    pool of ``workers`` processes (kept until :meth:`close`) or a Dask client.

    Calling it with a list of tunings (scenario overrides) returns, per tuning, ``{seed:
    (RMS torque rate, RMS attitude error after the onset)}`` averaged over the agents, or
    None where a run failed; :attr:`failures` keeps every failed tuning with its cause.
    """

    def __init__(self, workers: int | None = None, dask: str | None = None):
        self.failures: list[dict] = []
        self.evaluations = 0
        self.cpu_s = 0.0
        self._dask, self._workers = dask, workers or os.cpu_count() or 1
        self._pool = None
        if not dask:
            from hycosim.studies.sweep.execute import _worker_init

            self._pool = ProcessPoolExecutor(max_workers=self._workers,
                                             initializer=_worker_init)

    def __call__(self, scenario: str, sets: dict, tunings: list[dict], seeds: Sequence[int],
                 kind: str) -> list[dict[int, tuple[float, float]] | None]:
        from hycosim.studies.sweep.execute import dask_pool, run_batch

        batches = [[{"key": f"{i}:{s}", "case": i, "seed": s, "base": scenario,
                     "overrides": {**sets, "controller.kind": kind, **t, "seed": s},
                     "values": {}} for s in seeds] for i, t in enumerate(tunings)]
        if self._pool is None:  # Dask: the sweep's own connection, checks and failure rows
            assert self._dask is not None
            with dask_pool(batches, self._dask, self._workers) as done:
                by_case = {got[0]["case"]: got for got in done}
            rows = [by_case[i] for i in range(len(batches))]
        else:
            rows = list(self._pool.map(run_batch, batches))
        out = []
        for tuning, got in zip(tunings, rows, strict=True):
            self.evaluations += 1
            self.cpu_s += sum(r.get("cpu_time_s", 0.0) for r in got)
            bad = [r for r in got if r.get("status") == "failed"]
            if bad:
                self.failures.append({"scenario": scenario, "kind": kind, "tuning": tuning,
                                      "seed": bad[0]["seed"], "error": bad[0].get("error", "")})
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


def tune(out: Path, *, regimes: Sequence[str] | None = None, archs: Sequence[str] | None = None,
         budget: str = "full", workers: int | None = None, dask: str | None = None,
         sets: dict | None = None, seed: int = 0,
         progress: Callable[[str], None] | None = None) -> dict:
    """Search every (regime, architecture) and write ``out/tunings.toml``.

    Returns the tunings as :func:`load_tunings` reads them back.
    """
    regimes = list(regimes or plan.REGIMES)
    archs = list(archs or searched())
    for r in regimes:
        if r not in plan.REGIMES:
            raise ParameterError(f"`regime` must be one of {sorted(plan.REGIMES)}; got {r!r}")
    for a in archs:
        if a not in searched():
            raise ParameterError(f"`arch` must be one of {searched()}; got {a!r}")
    if budget not in BUDGETS:
        raise ParameterError(f"`budget` must be one of {sorted(BUDGETS)}; got {budget!r}")
    b = BUDGETS[budget]
    say = progress or (lambda text: None)
    ev = Evaluator(workers, dask)
    result: dict = {"meta": {"train_seeds": list(TRAIN_SEEDS), "budget": budget,
                             "sampler_seed": seed, "keep": KEEP}, "regimes": {}}
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    try:
        for r in regimes:
            scen = plan.REGIMES[r][0]
            for a in archs:
                arch = plan.arch(a)
                f0 = len(ev.failures)

                space = knobs(a)
                # what is not searched: a law's `switching`
                fixed = {k: v for k, v in arch.default_point.items() if k not in
                         {kn.key for kn in space}}

                def evaluate(tunings, scen=scen, kind=arch.kind):
                    return ev(scen, dict(sets or {}), tunings, TRAIN_SEEDS, kind)

                # the scenario's own tuning (the paper's) first: the search can only improve
                start = {**_scenario_tuning(scen, sets, space),
                         **{k: v for k, v in arch.default_point.items() if k not in fixed}}
                n = min(b["base"] + b["per_knob"] * len(space),
                        b["law_cap"] if a in LAW_LEVELS else b["cap"])
                res = search(space, evaluate, budget=n, batch=b["batch"], seed=seed,
                             start=[start], fixed=fixed)
                cert = certify(res, evaluate, proposals=b["proposals"], anchors=b["anchors"])
                result["regimes"].setdefault(r, {})[a] = _record(res, cert,
                                                                 ev.failures[f0:])
                # written as it goes: an interrupted search keeps what it finished
                write_tunings(out / "tunings.toml", result)
                say(f"regime {r}, {a}: {len(res.tried)} evaluations, "
                    f"{len(res.front)} on the frontier, "
                    f"{'converged' if cert.converged else f'{len(cert.beaten)} beat it'} "
                    f"({time.perf_counter() - t0:.0f} s)")
    finally:
        ev.close()
    result["meta"]["cpu_s"] = round(ev.cpu_s, 1)
    result["meta"]["wall_s"] = round(time.perf_counter() - t0, 1)
    write_tunings(out / "tunings.toml", result)
    return result


def _scenario_tuning(scenario: str, sets: dict | None, space: Sequence[Knob]) -> dict:
    """The knobs' values in the scenario as it loads (its own tuning), clipped into the
    knobs' ranges."""
    from hycosim.studies.scenario import load_scenario

    sc = load_scenario(scenario, dict(sets or {}))
    out = {}
    for k in space:
        _, table, name = k.key.split(".")
        v = getattr(sc.controller.tables[table], name)
        out[k.key] = v if k.choices else type(v)(min(max(v, k.low), k.high))
    return out


def _record(res: SearchResult, cert, failures: list[dict]) -> dict:
    """What is stored of one search."""
    return {"evaluations": len(res.tried) + len(cert.challengers),
            "search_evaluations": len(res.tried),
            "failed": len(res.failed) + sum(not c.ok for c in cert.challengers),
            "failures": [{"tuning": f["tuning"], "seed": f["seed"], "error": f["error"]}
                         for f in failures][:20],
            "ref": list(res.ref), "hypervolume": [list(h) for h in res.history],
            "converged": cert.converged, "challengers": len(cert.challengers),
            "beaten": [{"tuning": c.overrides, "x": c.x, "y": c.y, "beat": f.overrides}
                       for c, f in cert.beaten],
            "front_size": len(res.front),
            "points": [{"tuning": p.overrides, "x": p.x, "y": p.y}
                       for p in thin(res.front, KEEP)]}


def write_tunings(path: Path, tunings: dict) -> None:
    """``tunings`` as TOML (written atomically)."""
    import tomli_w

    tmp = path.with_suffix(".toml.tmp")
    tmp.write_text("# hycosim study tune: frontiers found by search (see studies/paper/tune.py)"
                   "\n" + tomli_w.dumps(tunings), encoding="utf-8")
    os.replace(tmp, path)


def load_tunings(path: Path = STORED) -> dict:
    """The stored tunings (:func:`tune`'s output)."""
    import tomllib

    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ParameterError(f"no stored tunings at {path}: run `hycosim study tune`") from None
