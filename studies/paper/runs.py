"""Running the study: the detail runs in this process (traces, event logs), the frontier
grids of every regime on the sweep machinery (local pool or Dask, seeds batched as one
fleet), the NMPC of Fig. 4; and the per-run table, one row per run (scenario,
controller, tuning, seed, every metric), written as CSV and Parquet.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import plan

if TYPE_CHECKING:
    from hycosim.studies.scenario import Scenario

__all__ = ["COLUMNS", "base_overrides", "read_table", "run_all", "write_table"]

#: The per-run table's columns: identity first, then the metrics (NaN where a run kind
#: does not measure one; the detail runs measure all).
COLUMNS = (
    "run", "regime", "scenario", "arch", "controller", "tuning", "overrides", "seed", "n_seeds",
    "heldout", "role", "deterministic", "source", "status", "error", "att", "att_all", "pos",
    "pos_all", "tau", "dtau",
    "tube_share", "switches", "qp_share", "active_share", "violations", "fallbacks",
    "projected", "clips", "fb_solver", "fb_infeasible", "fb_after_loss", "first_fallback_t",
    "last_fallback_t", "projections_inside_w", "w_outside_share", "lost", "lost_at",
    "formation", "cv", "late_att_max", "conv_factor", "iterations", "armijo_share",
    "cpu_us_per_agent_step",
)
#: The table's columns under the names ``hycosim run``'s summary.json gives the same
#: quantities (the files carry these, so a reader joins them with any sweep's table).
SUMMARY_NAMES = {"att": "rms_attitude_error_after_onset_rad", "att_all": "rms_attitude_error_rad",
                 "pos": "rms_position_error_after_onset_m", "pos_all": "rms_position_error_m",
                 "tau": "rms_torque_Nm", "dtau": "rms_torque_rate_Nm_per_s",
                 "active_share": "active_bound_share", "violations": "constraint_violations",
                 "formation": "formation_rms_error_m", "cv": "inter_agent_distance_cv"}


def base_overrides(duration: float | None, sets: dict | None) -> dict:
    """What every run of the study loads its scenario with beneath its own tuning: the
    study's ``--set`` and (taking precedence, as in ``hycosim run``) ``--duration``."""
    return {**(sets or {}), **({} if duration is None else {"duration": duration})}


def _deterministic(sc: Scenario) -> bool:
    """No random input: every seed gives the same run (reported once, n = 1)."""
    return not any(sc.disturbance.noise_sigma)


def _row(key, regime, sc, arch, overrides, seed, n_seeds, source, flat: dict,
         role: str = "scenario") -> dict:
    """A table row from a run's flattened summary (:func:`studies.sweep.flatten_summary`,
    plus its ``status``); ``role`` says what the run is for (:func:`plan.cases`), and
    ``heldout`` that its seed is none the search ran on."""
    from .plan import TRAIN_SEEDS

    n, dur = sc.formation.agents, sc.duration

    def mean(name):
        vals = [flat.get(f"{name}[{i}]") for i in range(n)]
        return math.nan if any(v is None for v in vals) else float(np.mean(vals))

    steps = max(round(dur / sc.dt), 1) * n
    cpu = flat.get("cpu_time_s")
    return {"run": key, "regime": regime, "scenario": sc.name, "arch": arch.key,
            "controller": arch.label, "tuning": plan.tuning_label(overrides),
            "overrides": json.dumps(overrides, sort_keys=True), "seed": seed,
            "n_seeds": n_seeds, "heldout": seed not in TRAIN_SEEDS, "role": role,
            "deterministic": _deterministic(sc), "source": source,
            "status": flat.get("status", "ok"), "error": str(flat.get("error") or ""),
            "att": mean("rms_attitude_error_after_onset_rad"),
            "att_all": mean("rms_attitude_error_rad"),
            "pos": mean("rms_position_error_after_onset_m"),
            "pos_all": mean("rms_position_error_m"),
            "tau": mean("rms_torque_Nm"), "dtau": mean("rms_torque_rate_Nm_per_s"),
            "tube_share": mean("time_in_tube_s") / dur, "switches": flat.get("switches", 0) / n,
            "active_share": flat.get("active_bound_steps", math.nan) / steps,
            "violations": flat.get("constraint_violations", math.nan),
            "fallbacks": flat.get("solver.fallbacks", 0),
            "projected": flat.get("solver.tube_inputs_projected", 0),
            "lost": flat.get("status") == "lost-control",
            "formation": flat.get("formation_rms_error_m", math.nan),
            "cv": flat.get("inter_agent_distance_cv", math.nan),
            "cpu_us_per_agent_step": math.nan if cpu is None else 1e6 * cpu / steps}


def _events(info, n0: int) -> list[tuple[int, float, int, str, str]]:
    """``(copy, t, agent, block, cause)`` of every logged fallback, projection and clip
    of a batch (a rolled-back step logs once), in that order (the whole tuple: two blocks'
    events at one instant keep one order from run to run)."""
    from hycosim.components.control.blocks import SwitchingController

    seen = set()
    for b in info.controllers:
        for c in (b.controllers.values() if isinstance(b, SwitchingController) else [b]):
            for t, i, cause in getattr(c, "events", ()):
                seen.add((i // n0, t, i % n0, c.name, cause))
    return sorted(seen)


def _w_outside(sc: Scenario, tr, n: int) -> tuple[float, np.ndarray]:
    """The realised disturbance of the attitude error model, ``w_k = xi_{k+1} - A xi_k -
    B u_k`` from the trace: the share of agent-steps after the onset where it leaves the
    tube's W (any component beyond its half-width, 1e-9 slack), and per agent and step
    whether it did."""
    from hycosim.components.quadrotor.attitude import attitude_error_model
    from hycosim.components.quadrotor.plant import QuadrotorParams
    from hycosim.studies.metrics import disturbance_onset

    p = sc.plant
    params = QuadrotorParams(**{k: getattr(p, k) for k in ("m", "Ixx", "Iyy", "Izz", "l", "C",
                                                          "t_max", "g")})
    dt = sc.dt
    A, B = attitude_error_model(params.inertia, dt)
    nb = np.array(sc.disturbance.tube_noise_bound, dtype=float)
    w_bar = np.concatenate([0.5 * dt ** 2 * nb, dt * nb])
    late = tr.t[:-1] >= disturbance_onset(sc) - 1e-9
    out = []
    for i in range(n):
        x, ref = tr[f"agent{i}.state"], tr[f"agent{i}.attitude_ref"]
        e = x[:, 6:9] - ref
        e[:, 2] = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi
        de = x[:, 9:12].copy()
        de[1:] -= np.diff(ref, axis=0) / dt
        xi = np.hstack([e, de])
        w = xi[1:] - xi[:-1] @ A.T - tr[f"agent{i}.torque_cmd"][:-1] @ B.T
        out.append((np.abs(w) > w_bar * (1 + 1e-9) + 1e-15).any(axis=1))
    bad = np.array(out)
    share = float(bad[:, late].mean()) if late.any() else math.nan
    return share, bad


def _late_att_max(tr, n: int) -> float:
    late = tr.t >= tr.t[-1] - 10.0
    return max(float(np.max(np.abs(tr[f"agent{i}.state"][late, 6:9]
                                   - tr[f"agent{i}.attitude_ref"][late]))) for i in range(n))


def _detail(key: str, scen: str, arch_key: str, overrides: dict, seeds, duration, out: Path,
            sets: dict | None = None, role: str = "scenario", *, book: Path | None = None,
            on_master=None, stop=None):
    """One detail run over its seeds (one seed where nothing is random): rows, events,
    seed 1's trace, summary and info (saved under ``out/runs/key``).

    ``book``: the folder of the study's records of finished detail runs (a resumed study
    takes a run it finds there instead of running it again; each run finished is recorded
    there). ``on_master`` hears of the run's master (a signal stops it at a step
    boundary) and of None after it; a run that a set ``stop`` ended is not finished:
    ``KeyboardInterrupt``."""
    from hycosim.automaton.exceptions import SimulationError
    from hycosim.studies.output import save_run
    from hycosim.studies.scenario import load_scenario
    from hycosim.studies.simulation import simulate_seeds
    from hycosim.studies.sweep import flatten_summary

    a = plan.arch(arch_key)
    sc = load_scenario(scen, {**base_overrides(duration, sets), **overrides})
    seeds = [seeds[0]] if _deterministic(sc) else list(seeds)
    kept = None if book is None else _kept_detail(book, key, sc, a, seeds, out)
    if kept is not None:
        return kept
    try:
        batch, info = simulate_seeds(sc, seeds, a.kind, on_master=on_master)
    finally:
        if on_master is not None:
            on_master(None)
    if stop is not None and stop.is_set() or batch[0][1]["status"] == "interrupted":
        raise KeyboardInterrupt  # stopped part-way: not a finished run
    if batch[0][1]["status"] == "failed":
        raise SimulationError(f"the study's {key} run failed: {batch[0][1]['error']['message']}")
    n0 = sc.formation.agents
    events = _events(info, n0)
    regime = next((r for r, (s, _) in plan.REGIMES.items() if s == scen), "")
    lost = [lost_of(s) for _, s in batch]
    # a fallback after the agent lost control says nothing about the optimiser
    events = [(c, t, i, blk, "after loss of control" if cause in _FALLBACKS and i in lost[c]
               and t > lost[c][i] else cause) for c, t, i, blk, cause in events]
    win = round(1.0 / sc.dt)
    rows = []
    for r, ((tr, s), seed) in enumerate(zip(batch, seeds, strict=True)):
        flat = {**flatten_summary(s), "status": s["status"]}
        row = _row(key, regime, replace(sc, seed=seed), a, overrides, seed, len(seeds),
                   "detail", flat, role)
        mine = [e for e in events if e[0] == r]
        fb = [e for e in mine if e[4] in (*_FALLBACKS, "after loss of control")]
        share, bad = _w_outside(sc, tr, n0)
        # a projection with the realised w inside W over the preceding second: the tube's
        # guarantee failed (x - z had no disturbance outside W to leave Z by)
        k = [round(e[1] / sc.dt) for e in mine]
        inside = sum(e[4] == "projection" and not bad[e[2], max(0, j - win):j].any()
                     for e, j in zip(mine, k, strict=True))
        sv = s["solver"]
        row.update(
            qp_share=sv["qp"] / sv["solves"] if sv["solves"] else 0.0,
            clips=sum(e[4] == "clip" for e in mine),
            fb_solver=sum(e[4] == "solver failure" for e in mine),
            fb_infeasible=sum(e[4] == "infeasible tightened problem" for e in mine),
            fb_after_loss=sum(e[4] == "after loss of control" for e in mine),
            first_fallback_t=min((e[1] for e in fb), default=math.nan),
            last_fallback_t=max((e[1] for e in fb), default=math.nan),
            projections_inside_w=inside, w_outside_share=share,
            lost_at=min(lost[r].values(), default=math.nan), late_att_max=_late_att_max(tr, n0))
        rows.append(row)
    tr, s = batch[0]
    save_run(out / "runs" / key, tr, s, info, figures=False)
    ev = [{"run": key, "scenario": sc.name, "seed": seeds[c], "t": t, "agent": i,
           "block": blk, "cause": cause} for c, t, i, blk, cause in events]
    per_seed = {k: np.array([row[k] for row in rows], dtype=float)
                for k in ("att", "pos", "pos_all", "att_all", "dtau", "tau", "cv", "formation",
                          "switches", "tube_share", "late_att_max")}
    if book is not None:
        _record_detail(book, key, sc, a.kind, seeds, rows, ev, s, per_seed)
    return rows, ev, {"sc": sc, "trace": tr, "summary": s, "info": info, "label": a.label,
                      "seeds": per_seed}


def _detail_identity(sc: Scenario, kind: str, seeds) -> str:
    """What a detail run's record must match to stand for the run: its loaded scenario,
    controller and seeds."""
    from hycosim.studies.scenario import run_identity

    return json.dumps({"scenario": run_identity(sc), "kind": kind, "seeds": list(seeds)},
                      sort_keys=True, default=str)


def _record_detail(book: Path, key: str, sc: Scenario, kind: str, seeds, rows, events,
                   summary: dict, per_seed: dict) -> None:
    """Record a finished detail run (its trace is already in ``runs/key``) for a resumed
    study: its rows, events, summary and per-seed metrics, in JSON that keeps NaN (what
    the run gave, to the bit)."""
    from hycosim.automaton.atomic import write_text
    from hycosim.automaton.jsonsafe import json_default

    (book / "details").mkdir(parents=True, exist_ok=True)
    write_text(book / "details" / f"{key}.json", json.dumps(
        {"identity": _detail_identity(sc, kind, seeds), "rows": rows, "events": events,
         "summary": summary, "per_seed": per_seed}, default=json_default))


def _kept_detail(book: Path, key: str, sc: Scenario, a: plan.Arch, seeds, out: Path):
    """A detail run an interrupted study finished (:func:`_record_detail`), as
    :func:`_detail` returns it, or None (not finished, or recorded for another run)."""
    from hycosim.automaton import Trace
    from hycosim.studies.builder import build
    from hycosim.studies.controllers import architecture
    from hycosim.studies.fmu_plant import fmu_plant

    path, trace = book / "details" / f"{key}.json", out / "runs" / key / "trace.npz"
    try:
        rec = json.loads(path.read_text())
        if rec["identity"] != _detail_identity(sc, a.kind, seeds):
            return None
        tr = Trace.load_npz(trace)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    # the info the figures read (the graph, the slots): the diagram built again, not run
    sk = replace(sc, controller=replace(sc.controller, kind=architecture(a.kind).kind))
    _, info = build(sk, layout="fleet", seeds=list(seeds),
                    plant_blocks=fmu_plant if sc.plant.kind == "fmu" else None)
    per_seed = {k: np.array(v, dtype=float) for k, v in rec["per_seed"].items()}
    return rec["rows"], rec["events"], {"sc": sc, "trace": tr, "summary": rec["summary"],
                                        "info": info, "label": a.label,
                                        "seeds": per_seed}


_FALLBACKS = ("solver failure", "infeasible tightened problem")


def lost_of(summary: dict) -> dict:
    """agent -> time control was lost, for the agents that lost it."""
    return {c["agent"]: c["lost_at_s"] for c in summary["control"] if not c["kept"]}


#: The most agents of one fleet of a frontier sweep: its cases of one architecture run as
#: fleets of tuning groups of up to this many agents (``run_sweep(fleet=...)``; each row is
#: its own run's). The cost per agent-step is flat from a few hundred agents on (the
#: study with fleets of up to 2048 agents: the same 234 s of CPU in its sweeps' runs, the
#: same rows, twice the peak memory); the summaries' trace of a fleet this size is about
#: 0.2 GB for a 30 s flight.
FLEET_AGENTS = 512


#: Expected CPU cost of a frontier sweep's agent-step by (scenario, controller kind), in
#: microseconds of one core, where it is far from :data:`SWEEP_US_DEFAULT` (measured from
#: the study's rows, ``cpu_time_s``, on 2 cores): the shared pool gives out the costliest
#: batches first (:func:`_shared_sweeps`). It orders the work only; no result depends on it.
SWEEP_US = {("regime-mismatch", "tube"): 48.0, ("regime-mismatch", "hybrid"): 12.0,
            ("regime-worst-case", "hybrid"): 9.0, ("regime-bounds", "hybrid"): 4.2,
            ("regime-bounds", "pd"): 2.9}
SWEEP_US_DEFAULT = 1.5
#: ... and by controller kind where it is far from it in every scenario: the Gauss-Newton
#: NMPC (``studies/benchmarks/nmpc_cost.py --frontier``: 2e2-5e2 us at the MPC's frontier
#: tunings), whose batch must start first or it is the study's tail.
KIND_US = {"nmpc": 350.0}


def _batch_cost(batch: list[dict], memo: dict) -> float:
    """A sweep batch's expected CPU seconds (:data:`SWEEP_US`; its runs' agent-steps)."""
    from hycosim.studies.scenario import load_scenario

    t = batch[0]
    kind = t["overrides"].get("controller.kind", "")
    if t["base"] not in memo:
        sc = load_scenario(t["base"], {k: v for k, v in t["overrides"].items()
                                       if k == "duration"})
        memo[t["base"]] = max(round(sc.duration / sc.dt), 1) * sc.formation.agents
    us = SWEEP_US.get((t["base"], kind), KIND_US.get(kind, SWEEP_US_DEFAULT))
    return us * 1e-6 * memo[t["base"]] * len(batch)


def _shared_sweeps(cases: dict, sweep, workers: int | None, duration, sets, stop,
                   phases=None) -> list[dict]:
    """Every regime's frontier sweep at once, each in a thread of its own, on one pool of
    worker processes (:class:`~studies.sweep.SharedPool`) that gives out the costliest
    batch of any regime first: the workers start once, and no regime waits at its end on
    its own longest batch. The rows come back in regime order, as one regime after the
    other gives them."""
    import os
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from hycosim.studies.sweep import SharedPool, run_batch

    memo: dict = {}
    lock = threading.Lock()

    def cost(batch):
        with lock:
            return _batch_cost(batch, memo)

    n = max(1, workers or os.cpu_count() or 1)
    with SharedPool(n, run=run_batch, cost=cost, stop=stop) as pool, \
            ThreadPoolExecutor(max(1, len(cases))) as threads:
        jobs = [threads.submit(sweep, regime, cs, pool.rows) for regime, cs in cases.items()]
        try:
            rows = [r for job in jobs for r in job.result()]
        except BaseException:
            pool.halt()  # the other regimes stop at once too
            raise
        if phases is not None:  # (read before the workers end)
            from hycosim.studies.sweep.pool import pids_cpu_s

            phases.add("sweep workers (start-up, the runs, their metrics)",
                       pids_cpu_s(pool.pids()))
        return rows


def _sweep_regime(regime: str, cases: list[tuple[plan.Arch, dict, str]], seeds, duration,
                  out: Path, workers, dask, sets: dict | None = None, on_row=None,
                  stop=None, executor=None, phases=None) -> list[dict]:
    """The frontier runs of one regime on the sweep machinery: one case per ``(arch,
    overrides, role)``, the cases of one architecture with their seeds as fleets of tuning
    groups (:data:`FLEET_AGENTS`), on ``executor`` where given (a shared pool's ``rows``:
    :func:`_shared_sweeps`). The sweep's folder is resumed: the runs an
    interrupted study stored there are kept, the others run. ``stop`` (a
    :class:`~studies.sweep.StopRequest`) stops it: ``KeyboardInterrupt``, its finished
    runs stored."""
    from hycosim.studies.scenario import load_scenario
    from hycosim.studies.sweep import run_sweep

    key, regime = regime, _base(regime)  # (a regime's NMPC sweep: its own seeds, folder)
    scen = plan.REGIMES[regime][0]
    spec: dict[str, Any] = {"name": f"frontier-{key}", "base": scen, "seeds": list(seeds),
            "set": base_overrides(duration, sets),
            "cases": [{"controller.kind": a.kind, **o} for a, o, _ in cases],
            "metrics": ["rms_attitude_error_after_onset_rad", "rms_torque_rate_Nm_per_s"]}
    res = run_sweep(spec, out / "sweeps" / key, workers=workers, dask=dask, figures=False,
                    progress=False, batch=len(seeds), on_row=on_row, resume=True, stop=stop,
                    fleet=FLEET_AGENTS, executor=executor)
    if res.interrupted:
        raise KeyboardInterrupt  # a signal (or a lost scheduler): the study stops here too
    if phases is not None:
        phases.add("sweep runs (their own CPU, in the workers)", res.cpu_time_s)
    rows, loaded = [], {}
    for r in res.rows:
        a, o, role = cases[r["case"]]
        if r["case"] not in loaded:  # once per case (a load costs a millisecond)
            loaded[r["case"]] = load_scenario(scen, {**spec["set"], **o})
        sc = replace(loaded[r["case"]], seed=r["seed"])
        rows.append(_row(f"{regime}:{a.key}:{r['case']}", regime, sc, a, o, r["seed"],
                         len(seeds), "sweep", r, role))
    return rows


#: The tunings of the NMPC's rows (Fig. 4): the paper's fixed step and the Armijo search.
NMPC_FIXED_STEP, NMPC_ARMIJO = "alpha=0.2 (paper)", "Armijo line search"


def _nmpc_rows(nm: dict) -> list[dict]:
    """Fig. 4 as rows: the paper's fixed step and the Armijo search, each deterministic
    (n = 1): the measured convergence factor, iterations and Armijo share."""
    out = []
    for tuning, hist, iters, armijo in (
            (NMPC_FIXED_STEP, nm["fixed_step_history"], len(nm["fixed_step_history"]) - 1,
             math.nan),
            (NMPC_ARMIJO, nm["histories"][0], float(np.mean(nm["iterations"])),
             float(np.mean(nm["armijo"])))):
        out.append({"run": "nmpc", "regime": "", "scenario": "attitude error model",
                    "arch": "nmpc", "controller": "Gauss-Newton NMPC", "tuning": tuning,
                    "overrides": "{}", "seed": 0, "n_seeds": 1, "deterministic": True,
                    "source": "detail", "status": "ok", "conv_factor": convergence_factor(hist),
                    "iterations": iters, "armijo_share": armijo})
    return out


def convergence_factor(history) -> float:
    """The measured linear convergence factor of a cost sequence: the geometric mean of
    the ratios of successive decreases ``(f_{k+1} - f_{k+2}) / (f_k - f_{k+1})`` while a
    decrease is above 1e-12 of the first (0 for convergence in one step; a quadratic rate
    drives the ratios to 0, a linear one holds them at its factor)."""
    f = np.asarray(history, dtype=float)
    d = -np.diff(f)
    keep = d > 1e-12 * max(abs(d[0]) if len(d) else 0.0, 1e-300)
    d = d[: np.argmin(keep) if not keep.all() else len(d)]
    if len(d) < 2:
        return 0.0
    return float(np.exp(np.mean(np.log(d[1:] / d[:-1]))))


def _sweep_cases(quick: bool) -> dict[str, list[tuple[plan.Arch, dict, str]]]:
    """Per regime, the runs the sweeps make (:func:`plan.cases`: the stored frontiers,
    their checks, the hand tunings, the scenario's own tunings) less the scenario tunings
    a detail run already measures; a regime's NMPC runs (on their own seeds,
    :func:`plan.nmpc_seeds`) under the key ``<regime>-nmpc``."""
    done = {(scen, a, json.dumps(o, sort_keys=True)) for _, scen, a, o in plan.DETAIL}
    out: dict[str, list[tuple[plan.Arch, dict, str]]] = {}
    for reg, (scen, _) in plan.REGIMES.items():
        cs = [(a, o, role) for a in plan.archs() for role, o in plan.cases(reg, a.key, quick)
              if not (role == "scenario"
                      and (scen, a.key, json.dumps(o, sort_keys=True)) in done)]
        out[reg] = [c for c in cs if c[0].key != "nmpc"]
        if len(out[reg]) < len(cs):
            out[f"{reg}{_NMPC}"] = [c for c in cs if c[0].key == "nmpc"]
    return out


_NMPC = "-nmpc"


def _base(key: str) -> str:
    """The regime of a sweep key (``a`` or ``a-nmpc``)."""
    return key.removesuffix(_NMPC)


def _seeds(key: str, quick: bool) -> tuple[int, ...]:
    """The seeds of a sweep key: the study's, or the NMPC's (:data:`plan.NMPC`)."""
    if key.endswith(_NMPC):
        return plan.nmpc_seeds(quick)
    return plan.QUICK_SEEDS if quick else plan.SEEDS


#: Expected CPU cost of one agent-step by kind of run, in microseconds of one core (their
#: ratios are what matters: the progress bar's ETA is elapsed time over the share of the
#: expected cost done). Measured on the study on 2 cores: a frontier sweep's batched
#: fleet records nothing but its metrics; a detail run keeps its trace and event log and
#: measures every metric.
COST_US = {"sweep": 1.8, "detail": 4.5, "nmpc": KIND_US["nmpc"]}


def run_cost(sc: Scenario, kind: str, seeds: int = 1) -> float:
    """Expected CPU seconds of ``seeds`` runs of ``sc`` of ``kind`` (:data:`COST_US`)."""
    steps = max(round(sc.duration / sc.dt), 1)
    return COST_US[kind] * 1e-6 * steps * sc.formation.agents * seeds


def planned_work(quick: bool, duration: float | None = None, sets: dict | None = None
                 ) -> tuple[int, float]:
    """How many runs (seeds) :func:`run_all` makes and their expected CPU seconds
    (:func:`run_cost`): the progress bar's total."""
    from hycosim.studies.scenario import load_scenario

    n = len(plan.QUICK_SEEDS if quick else plan.SEEDS)
    over = base_overrides(duration, sets)
    runs, cost = 0, 0.0
    for _, scen, _, _ in plan.DETAIL:
        sc = load_scenario(scen, over)
        k = 1 if _deterministic(sc) else n
        runs, cost = runs + k, cost + run_cost(sc, "detail", k)
    for key, cs in _sweep_cases(quick).items():
        sc = load_scenario(plan.REGIMES[_base(key)][0], over)
        if key.endswith(_NMPC):
            k = len(_seeds(key, quick))
            runs, cost = runs + k * len(cs), cost + run_cost(sc, "nmpc", k * len(cs))
            continue
        runs, cost = runs + n * (len(cs) + 1), \
            cost + run_cost(sc, "sweep", n * len(cs)) + run_cost(sc, "detail", n)
    return runs, cost


def run_all(out: Path, *, quick: bool, duration: float | None, workers: int | None,
            dask: str | None, bar, sets: dict | None = None, stop=None, on_master=None,
            book: Path | None = None, phases=None, on_detail=None
            ) -> tuple[list[dict], list[dict], dict]:
    """Every run of the study: (table rows, event rows, detail runs by key).

    The frontier sweeps of every regime run at once on one pool of the sweep machinery's
    workers (:func:`_shared_sweeps`; with Dask, one regime after the other) while this
    process runs the detail runs (threads wait on the pool), so both cores stay busy.
    ``bar.update(runs, note, cost=...)`` hears of every finished run with its expected CPU
    seconds (:func:`run_cost`); a sweep's rows as they come.

    Resumable: each finished run stays in ``out`` (a sweep's rows in its row store, a
    detail run's record in ``book``, see :func:`_detail`), and a run found there is not
    run again. ``stop`` (a :class:`~studies.sweep.StopRequest`, set by a signal) ends
    the sweeps at their next run and the detail runs at a step boundary
    (``on_master``: see :func:`_detail`): ``KeyboardInterrupt``, every finished run kept.
    ``phases`` (:class:`~studies.paper.compute.Phases`) gets the CPU of the detail runs
    and of the sweeps; ``on_detail(key, detail)`` hears of each detail run as it is done.
    """
    from concurrent.futures import ThreadPoolExecutor

    seeds = plan.QUICK_SEEDS if quick else plan.SEEDS
    cases = _sweep_cases(quick)

    def sweep(regime, cs, executor=None):
        from hycosim.studies.scenario import load_scenario

        if stop is not None and stop.is_set():
            raise KeyboardInterrupt
        one = run_cost(load_scenario(plan.REGIMES[_base(regime)][0],
                                     base_overrides(duration, sets)),
                       "nmpc" if regime.endswith(_NMPC) else "sweep")
        heard = [0]

        def row_done(row, reg=regime, c=one, n=heard):
            n[0] += 1
            bar.update(1, note=f"frontiers of regime {reg}", cost=c)

        mine = _sweep_regime(regime, cs, _seeds(regime, quick), duration, out, workers, dask,
                             sets, on_row=row_done, stop=stop, executor=executor,
                             phases=phases)
        if len(mine) > heard[0]:  # runs an interrupted study had finished
            bar.update(len(mine) - heard[0], note=f"frontiers of regime {regime} (kept)",
                       cost=one * (len(mine) - heard[0]))
        return mine

    def sweeps():
        if dask is not None:  # the cluster's own queue: one regime after the other
            return [r for regime, cs in cases.items() for r in sweep(regime, cs)]
        return _shared_sweeps(cases, sweep, workers, duration, sets, stop, phases)

    def detail(*args, **kw):
        import contextlib

        with contextlib.nullcontext() if phases is None else phases(
                "detail runs (this process's main thread)"):
            return _detail(*args, **kw, book=book, on_master=on_master, stop=stop)

    rows, events, details = [], [], {}
    with ThreadPoolExecutor(1) as pool:
        swept = pool.submit(sweeps)
        try:
            for key, scen, a, over in plan.DETAIL:
                r, ev, d = detail(key, scen, a, over, seeds, duration, out, sets)
                rows += r
                events += ev
                details[key] = d
                if on_detail is not None:
                    on_detail(key, d)
                bar.update(len(r), note=key, cost=run_cost(d["sc"], "detail", len(r)))
            rows += swept.result()
        except BaseException:
            if stop is not None:  # the sweeps stop too, at their next run
                stop.set()
            raise
    for regime, (scen, _) in plan.REGIMES.items():
        # the null at the hybrid's own measured tube share and switching rate (scenario
        # tuning): random slots of length T at share s switch 2 s (1 - s) / T times a
        # second, so T = 2 s (1 - s) / rate
        own = plan.arch("hybrid").default_tuning
        hyb = [r for r in rows if r["scenario"] == scen and r["arch"] == "hybrid"
               and r["tuning"] == own]
        share = min(max(round(float(np.mean([r["tube_share"] for r in hyb])), 3), 0.001), 1.0)
        from hycosim.studies.scenario import load_scenario

        sc = load_scenario(scen, base_overrides(duration, sets))
        rate = float(np.mean([r["switches"] for r in hyb])) / sc.duration
        period = 2 * share * (1 - share) / rate if rate > 0 else sc.duration
        period = float(min(max(round(period / sc.dt) * sc.dt, sc.dt), sc.duration))
        r, ev, d = detail(f"null_{regime}", scen, "sw_random",
                          {"controller.hybrid.switching": "random",
                           "controller.hybrid.switch_level": share,
                           "controller.hybrid.switch_period": period},
                          seeds, duration, out, sets, role="null")
        rows += r
        events += ev
        bar.update(len(r), note=f"random time share at the hybrid's share, regime {regime}",
                   cost=run_cost(d["sc"], "detail", len(r)))
    return rows, events, details


def write_table(out: Path, rows: list[dict], name: str = "runs") -> list[Path]:
    """``name.csv`` (always) and ``name.parquet`` (with pyarrow) of ``rows``."""
    cols = list(COLUMNS) if name == "runs" else list(dict.fromkeys(k for r in rows for k in r))
    names = SUMMARY_NAMES if name == "runs" else {}
    paths = [out / f"{name}.csv"]
    with open(paths[0], "w", newline="") as f:
        w = csv.DictWriter(f, [names.get(c, c) for c in cols], restval="")
        w.writeheader()
        for r in rows:
            w.writerow({names.get(k, k): ("" if isinstance(v, float) and math.isnan(v) else v)
                        for k, v in r.items()})
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:  # the `parquet` extra: CSV alone then
        return paths
    table = pa.Table.from_pylist([{names.get(k, k): r.get(k, None if k not in _FLOATS
                                                          else math.nan)
                                   for k in cols} for r in rows])
    pq.write_table(table, out / f"{name}.parquet")
    return [*paths, out / f"{name}.parquet"]


_TEXT = ("run", "regime", "scenario", "arch", "controller", "tuning", "overrides", "role",
         "source", "status", "error")
_BOOL = ("heldout", "deterministic", "lost")
_FLOATS = tuple(c for c in COLUMNS if c not in _TEXT + _BOOL + ("seed", "n_seeds"))


def read_table(path: Path) -> list[dict]:
    """The per-run table back from its CSV (types restored; empty = NaN; the columns under
    their short names again, :data:`SUMMARY_NAMES`)."""
    short = {v: k for k, v in SUMMARY_NAMES.items()}
    out = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row: dict = {}
            for k, v in ((short.get(k, k), v) for k, v in r.items()):
                if k in _TEXT:
                    row[k] = v
                elif k in _BOOL:
                    row[k] = v == "True"
                elif k in ("seed", "n_seeds"):
                    row[k] = int(v)
                else:
                    row[k] = float(v) if v != "" else math.nan
            out.append(row)
    return out
