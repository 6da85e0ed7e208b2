"""``hycosim study paper``: the paper's claims C1-C8 judged on frontiers.

For each regime (paper-noise, paper-bounds, paper-bursts) every architecture - MPC only,
tube-MPC only, the hybrid, a PD on the error, the attitude PID, the PID cascade, a
clipped LQR - and the switching laws (the paper's error guard, a guard on predicted
constraint activity, one on the disturbance estimate, a random time share as the null)
runs over its tuning grid on paired seeds (:mod:`studies.paper.plan`), on the sweep
machinery; the runs behind the paper's figures run here with their traces and event
logs, and the fault envelope against the analytic trim limit. Writes ``runs.csv`` and
``runs.parquet`` (one row per run), ``events.csv``, ``claims.json`` (recomputable from
the table alone), ``frontiers.json``, ``switching.json``, ``fault_envelope.json``, the
figures, ``REPORT.md`` and ``report.html`` (one self-contained page with the noisy run's
animation). ``--quick``: fewer seeds and grid points, the same figures.
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from . import plan

__all__ = ["ENVELOPE", "FAULT_ETAS", "STUDY_FILES", "fault_envelope", "register", "run_study"]


def register(sub) -> None:
    p = sub.add_parser("study", help="reproduce a study (paper)",
                       description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("name", choices=("paper",), help="the study to run")
    p.add_argument("--out", default="runs/paper-study", help="output folder")
    p.add_argument("--force", action="store_true",
                   help="replace the results of an earlier study in --out")
    p.add_argument("--duration", type=float, default=None, help="override the duration (s)")
    p.add_argument("--quick", action="store_true",
                   help=f"{len(plan.QUICK_SEEDS)} seeds and fewer grid points (same figures)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes of the frontier sweeps (default: the CPU count)")
    p.add_argument("--dask", default=None,
                   help="run the frontier sweeps on Dask: a scheduler address or 'local'")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    claims = run_study(Path(args.out), duration=args.duration, force=args.force,
                       quick=args.quick, workers=args.workers, dask=args.dask)
    for c in claims:
        print(f"{c['id']}: {'HOLDS' if c['holds'] else 'DOES NOT HOLD'} - {c['measured']}")
    print(f"report: {Path(args.out) / 'REPORT.md'} (one page: {Path(args.out) / 'report.html'})")
    return 0


#: What the study writes at the top of its folder (a rerun with force replaces all of them).
STUDY_FILES = ("runs", "sweeps", "figures", "runs.csv", "runs.parquet", "events.csv",
               "events.parquet",
               "claims.json", "frontiers.json", "switching.json", "fault_envelope.json",
               "animation.gif", "report.html", "REPORT.md")


def run_study(out: Path, duration: float | None = None, force: bool = False, *,
              quick: bool = False, workers: int | None = None, dask: str | None = None
              ) -> list[dict]:
    """Run the study into ``out`` (locked, committed atomically; see studies.output) and
    return its claims."""
    from studies.output import OutputDir

    with OutputDir(out, STUDY_FILES, force=force, last="REPORT.md") as od:
        return _run_study(od.staging, duration, quick, workers, dask)


#: Rotor-0 efficiencies of the fault envelope (agent 1, from t = 10 s), from mild to past
#: the analytic trim limit (1/1.4 = 0.714 for the x500); each controller's sweep stops at
#: its first loss of control.
FAULT_ETAS = (0.9, 0.8, 0.75, 0.73, 0.72, 0.71, 0.70, 0.65)
FAULT_ETAS_QUICK = (0.8, 0.72, 0.70)

#: The controllers of the fault envelope: (controller, overrides, label).
ENVELOPE = (("hybrid", {}, "hybrid"), ("mpc", {}, "MPC"), ("tube", {}, "tube-MPC"),
            ("pid-attitude", {"controller.pid_tuning": "tube"}, "attitude PID (matched)"))


def _run_study(out: Path, duration, quick: bool, workers, dask) -> list[dict]:
    from automaton.progress import progress
    from studies.output import write_json

    from .claims import evaluate, frontier_tables, switching_table
    from .figures import _figures
    from .report import write_reports
    from .runs import _nmpc_rows, planned_runs, run_all, write_table

    seeds = plan.QUICK_SEEDS if quick else plan.SEEDS
    t0, cpu0 = time.perf_counter(), time.process_time()
    # the runs, and three steps: the fault envelope, the NMPC, the figures and report
    with progress(planned_runs(quick, duration) + 3, "study paper", "run") as bar, \
            _side_process() as side:
        bar.write(f"study paper: {len(plan.grid(quick))} tunings x {len(plan.REGIMES)} regimes "
                  f"x {len(seeds)} seeds on the sweep machinery, {len(plan.DETAIL)} detail runs")
        # independent of every other run: the fault envelope and the NMPC of Fig. 4 in a
        # process of their own, beside the sweeps' pool and the detail runs here
        envelope = side.submit(fault_envelope, FAULT_ETAS_QUICK if quick else FAULT_ETAS,
                               duration=duration)
        nmpc = side.submit(_nmpc_run, _nominal(duration))
        rows, events, details = run_all(out, quick=quick, duration=duration, workers=workers,
                                        dask=dask, bar=bar)
        anim = side.submit(_animation, out, details["noise"]["sc"])
        envelope = envelope.result()
        bar.update(1, note="fault envelope")
        details["nmpc"] = nmpc.result()
        rows += _nmpc_rows(details["nmpc"])
        bar.update(1, note="NMPC (Fig. 4)")
        write_table(out, rows)
        write_table(out, events, "events")
        claims = evaluate(rows)
        tables = frontier_tables(rows)
        switching = switching_table(rows)
        (out / "figures").mkdir(exist_ok=True)
        fronts = [side.submit(_frontier_figure, out / "figures", rows, r) for r in plan.REGIMES]
        _figures(out / "figures", details, envelope)
        for f in fronts:
            f.result()
        write_json(out / "claims.json", claims)
        write_json(out / "frontiers.json", _jsonable(tables))
        write_json(out / "switching.json", _jsonable(switching))
        write_json(out / "fault_envelope.json", envelope)
        write_reports(out, claims, tables, switching, events, envelope,
                      _fault_note(details, envelope), len(seeds), quick,
                      (anim.result(), "paper-noise, hybrid controller: each quadrotor drawn "
                       "with its attitude and coloured by its mode (MPC / TUBE), its trail, "
                       "its slot, the graph edges and the leader's reference."))
        bar.update(1, note="figures and report")
    sys.stderr.write(f"study paper: {len(rows)} runs in {time.perf_counter() - t0:.0f} s "
                     f"({_cpu(cpu0)})\n")
    return claims


def _side_process():
    """One spawned worker process for the jobs that need nothing else of the study."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"))


def _frontier_figure(folder: Path, rows: list[dict], regime: str) -> Path:
    from .figures import frontier_figure, plt

    return frontier_figure(plt(), folder, rows, regime)


def _nominal(duration: float | None) -> dict:
    from studies.scenario import load_scenario

    return load_scenario("paper-nominal", {} if duration is None else {"duration": duration})


def _animation(out: Path, sc: dict) -> Path:
    """The noisy run's animation (small and at 6 frames/s, so that it costs seconds)."""
    from studies.animate import animate_run

    return animate_run(out / "runs" / "noise", out / "animation.gif", fps=6, speed=2.0, dpi=70,
                       scenario=sc).path


def _cpu(cpu0: float) -> str:
    """CPU seconds of this process and of its finished children (the pools): what the
    study costs however busy the machine is."""
    own = time.process_time() - cpu0
    try:
        import resource
    except ImportError:  # Windows: this process only
        return f"{own:.0f} s CPU here"
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return f"{own:.0f} s CPU here, {ru.ru_utime + ru.ru_stime:.0f} s in worker processes"


def _jsonable(obj):
    """Frontier points without their per-seed rows (those are in runs.csv)."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items() if k != "by_seed"}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def fault_envelope(etas=FAULT_ETAS, controllers=ENVELOPE, duration: float | None = None,
                   scenario: str = "paper-fault") -> dict:
    """Sweep the efficiency of ``scenario``'s faulty rotor down ``etas`` per controller:
    the smallest eta each survives without loss of control (each sweep stops at the
    first loss), beside the analytic trim limit of :func:`fault_trim_limit`.

    The fault scenario has no noise, so one seed is the whole story here.
    """
    from components.quadrotor.plant import QuadrotorParams, torque_bounds
    from components.quadrotor.trim import fault_trim_limit
    from studies.run import simulate_scenario
    from studies.scenario import load_scenario

    base = load_scenario(scenario, {} if duration is None else {"duration": duration})
    ft = base.fault[0]
    params = QuadrotorParams(**{k: getattr(base.plant, k) for k in ("m", "Ixx", "Iyy", "Izz", "l",
                                                               "C", "t_max", "g")})
    limit = fault_trim_limit(params, torque_bounds(params))[ft.rotor]
    out = {"scenario": scenario, "agent": ft.agent, "rotor": ft.rotor,
           "t_start": ft.t_start, "duration_s": base.duration,
           "eta_limit": limit["eta_min"], "binding": limit["binding"], "controllers": []}
    for ctl, extra, label in controllers:
        tried, survived = [], None
        # a run that ends before the fault starts tests nothing: no runs
        for eta in etas if base.duration > ft.t_start else ():
            sc = load_scenario(scenario, {**({} if duration is None else {"duration": duration}),
                                          **extra, "fault": [{**asdict(ft), "eta": eta}]})
            s = simulate_scenario(sc, ctl)[1]
            lost = [c for c in s["control"] if not c["kept"]]
            tried.append({"eta": eta, "status": s["status"],
                          "lost_at_s": lost[0]["lost_at_s"] if lost else None,
                          "reason": lost[0]["reason"] if lost else None})
            if lost:
                break
            survived = eta
        out["controllers"].append({"controller": ctl, "label": label, "eta_survived": survived,
                                   "runs": tried})
    return out


def _nmpc_run(sc: dict, steps: int = 150) -> dict:
    """The Gauss-Newton NMPC (gyroscopic terms, Armijo) in closed loop on the nonlinear
    attitude error model from 20 deg errors and a 1 rad/s yaw rate (the paper's Fig. 4)."""
    from components.quadrotor.nmpc import GaussNewtonMPC
    from components.quadrotor.plant import QuadrotorParams, torque_bounds

    c, dt = sc.controller, sc.dt
    params = QuadrotorParams()
    tau = torque_bounds(params)
    du = np.array(c.du_max)
    Q = np.diag([c.q_angle] * 3 + [c.q_rate] * 3)
    gn = GaussNewtonMPC(params.inertia, dt, c.Np, c.Nc, Q, c.r_rate * np.eye(3),
                        -tau, tau, -du, du)
    x = np.array([np.radians(20), -np.radians(20), np.radians(20), 0.0, 0.0, 0.3])
    # The first (cold) solve with the paper's fixed step alpha = 0.2, for comparison.
    fixed = GaussNewtonMPC(params.inertia, dt, c.Np, c.Nc, Q, c.r_rate * np.eye(3),
                           -tau, tau, -du, du, alpha=0.2, max_iter=40)
    fixed.solve(x, np.zeros(3))
    u = np.zeros(3)
    hist, armijo, iters, us, xs = [], [], [], [], [x]
    for _ in range(steps):
        u = gn.solve(x, u)
        hist.append(list(gn.history))
        armijo.append(all(gn.armijo_ok))
        iters.append(gn.iterations)
        us.append(gn.time_us)
        x = gn.step(x, u)
        xs.append(x)
    return {"histories": hist, "armijo": armijo, "iterations": iters, "time_us": us,
            "states": np.array(xs), "dt": dt, "fixed_step_history": list(fixed.history)}



def _fault_note(runs: dict, env: dict) -> str:
    """What paper-fault's hybrid run did, and why (from the run and the trim limit)."""
    sc, s = runs["fault"]["sc"], runs["fault"]["summary"]
    ft = sc.fault[0]
    lost = "; ".join(f"agent {c['agent']} lost control at t = {c['lost_at_s']:.4g} s "
                     f"({c['reason']})" for c in s["control"] if not c["kept"])
    return (f"paper-fault keeps its honest outcome ({s['status']}): from t = "
            f"{ft.t_start:g} s rotor {ft.rotor} of agent {ft.agent} gives "
            f"{ft.eta:.0%} of its thrust, below the analytic trim limit eta = "
            f"{env['eta_limit']:.3f} (set by the {env['binding']} bound, Fig. 13): holding "
            f"roll, pitch and yaw needs more yaw torque than the bound, so no controller "
            f"within the bounds can; {lost or 'no agent lost control'}.")
