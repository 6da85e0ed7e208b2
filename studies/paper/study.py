"""``hycosim study paper``: the paper's figures and claims C1-C8, measured over seeds.

Runs ``paper-nominal``, ``paper-noise`` (the hybrid controller, the primary
MPC alone, tube-MPC alone, the paper's exact switching, the consensus law with
an attitude PID of the tube's gains, the PID cascade), ``paper-maneuver``
(where the torque bounds bind) and ``paper-fault``, each over :data:`SEEDS` as
one fleet of independent copies; an eps sweep of the hybrid and the fault
envelope against the analytic trim limit. Writes one PNG per figure,
``claims.json`` (per claim: statement, verdict, measured mean, 95 % CI,
n_seeds, scenarios, threshold and its reason), ``eps_sweep.json``,
``fault_envelope.json``, ``REPORT.md`` and ``report.html``, the same on one
self-contained page with the noisy run's animation (``animation.gif``).
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from .figures import SEEDS, _att_err, _figures
from .stats import _ci

__all__ = ["ENVELOPE", "EPS_SWEEP", "FAULT_ETAS", "RUNS", "SEEDS", "fault_envelope", "register",
           "run_study"]


def register(sub) -> None:
    p = sub.add_parser("study", help="reproduce a study (paper)",
                       description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("name", choices=("paper",), help="the study to run")
    p.add_argument("--out", default="runs/paper-study", help="output folder")
    p.add_argument("--force", action="store_true",
                   help="replace the results of an earlier study in --out")
    p.add_argument("--duration", type=float, default=None, help="override the duration (s)")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    claims = run_study(Path(args.out), duration=args.duration, force=args.force)
    for c in claims:
        print(f"{c['id']}: {'HOLDS' if c['holds'] else 'DOES NOT HOLD'} - {c['measured']}")
    print(f"report: {Path(args.out) / 'REPORT.md'} (one page: {Path(args.out) / 'report.html'})")
    return 0


#: What the study writes at the top of its folder (a rerun with force replaces all of them).
STUDY_FILES = ("runs", "figures", "claims.json", "eps_sweep.json", "fault_envelope.json",
               "REPORT.md")


def run_study(out: Path, duration: float | None = None, force: bool = False) -> list[dict]:
    """Run the study into ``out`` (locked, committed atomically; see studies.output)."""
    from studies.output import OutputDir

    with OutputDir(out, STUDY_FILES, force=force, last="REPORT.md") as od:
        return _run_study(od.staging, duration)



#: The study's runs: (key, scenario, controller, scenario overrides, label). Every run is
#: ``len(SEEDS)`` seeds as one fleet (``studies.run.simulate_seeds``); seed 1 is saved.
RUNS = (
    ("nominal", "paper-nominal", "hybrid", {}, "hybrid"),
    ("noise", "paper-noise", "hybrid", {}, "hybrid"),
    ("noise_mpc", "paper-noise", "mpc", {}, "MPC only"),
    ("noise_tube", "paper-noise", "tube", {}, "tube-MPC only"),
    ("noise_exact", "paper-noise", "hybrid", {"controller.hysteresis": 0.0,
                                              "controller.dwell": 0.0},
     "hybrid, exact switching (no hysteresis, no dwell)"),
    ("noise_dwell_exit", "paper-noise", "hybrid", {"controller.dwell_edges": "to-mpc"},
     "hybrid, dwell on TUBE -> MPC only"),
    ("noise_pid_att", "paper-noise", "pid-attitude", {"controller.pid_tuning": "tube"},
     "consensus law + attitude PID (tube-matched gains)"),
    ("noise_pid", "paper-noise", "pid", {}, "PID cascade (position + attitude PID)"),
    ("maneuver", "paper-maneuver", "hybrid", {}, "hybrid"),
    ("maneuver_mpc", "paper-maneuver", "mpc", {}, "MPC only"),
    ("maneuver_tube", "paper-maneuver", "tube", {}, "tube-MPC only"),
    ("fault", "paper-fault", "hybrid", {}, "hybrid"),
)

#: The eps values of the sweep (the hybrid on paper-noise; 7e-4, the scenario's, is the
#: ``noise`` run).
EPS_SWEEP = (3e-4, 5e-4, 7e-4, 1e-3, 1.5e-3, 2e-3, 3e-3)

#: Rotor-0 efficiencies of the fault envelope (agent 1, from t = 10 s), from mild to past
#: the analytic trim limit (1/1.4 = 0.714 for the x500); each controller's sweep stops at
#: its first loss of control.
FAULT_ETAS = (0.9, 0.8, 0.75, 0.73, 0.72, 0.71, 0.70, 0.65)

#: The controllers of the fault envelope: (controller, overrides, label).
ENVELOPE = (("hybrid", {}, "hybrid"), ("mpc", {}, "MPC"), ("tube", {}, "tube-MPC"),
            ("pid-attitude", {"controller.pid_tuning": "tube"}, "attitude PID (matched)"))


def _run_study(out: Path, duration: float | None) -> list[dict]:
    from studies.output import write_json
    from studies.scenario import load_scenario

    over = {} if duration is None else {"duration": duration}
    runs = {}
    for key, scen, ctl, extra, label in RUNS:
        runs[key] = _batch(load_scenario(scen, {**over, **extra}), ctl, key, out)
        runs[key]["label"] = label
    runs["nmpc"] = _nmpc_run(runs["nominal"]["sc"])
    sweep = {eps: runs["noise"]["seeds"] if eps == runs["noise"]["sc"]["controller"]["eps"]
             else _batch(load_scenario("paper-noise", {**over, "controller.eps": eps}),
                         "hybrid", f"eps {eps:g}")["seeds"] for eps in EPS_SWEEP}
    envelope = fault_envelope(FAULT_ETAS, duration=duration)
    figs = _figures(out / "figures", runs, sweep, envelope)
    claims = _claims(runs, figs, sweep, envelope)
    write_json(out / "claims.json", claims)
    write_json(out / "fault_envelope.json", envelope)
    write_json(out / "eps_sweep.json", [{"eps": e, **{k: _ci(v[k]) for k in
                                                      ("att", "dtau", "tau", "switches")}}
                                        for e, v in sweep.items()])
    (out / "REPORT.md").write_text(_report(runs, claims, sweep, envelope))
    _html_report(out, runs, claims, sweep, envelope)
    return claims


def _batch(sc: dict, controller: str, key: str, out: Path | None = None) -> dict:
    """``sc`` over :data:`SEEDS` as one fleet: the per-seed numbers of :func:`_scalars`,
    seed 1's trace and summary (saved under ``out/runs/key``) and the info."""
    from automaton.exceptions import SimulationError
    from studies.run import save_run, simulate_seeds

    batch, info = simulate_seeds(sc, SEEDS, controller)
    if batch[0][1]["status"] == "failed":
        raise SimulationError(f"the study's {key} run failed: {batch[0][1]['error']['message']}")
    tr, summ = batch[0]
    if out is not None:
        save_run(out / "runs" / key, tr, summ, info, figures=False)
    per = [_scalars(sc, t, s) for t, s in batch]
    seeds = {k: np.array([p[k] for p in per], dtype=float) for k in per[0]}
    return {"sc": sc, "trace": tr, "summary": summ, "info": info, "seeds": seeds,
            "summaries": [s for _, s in batch]}


def _scalars(sc: dict, tr, s: dict) -> dict:
    """One seed's numbers: means over agents of the summary's metrics (errors after the
    disturbance onset), switching, solver shares and the nominal convergence."""
    m, sv, n = s["metrics"], s["solver"], s["agents"]
    late = tr.t >= tr.t[-1] - 10.0
    to_tube = [x["t"] for x in s["switches"] if x["to"] == "TUBE"]
    steps = max(s["steps"], 1) * n
    def mean(v):  # null: the run ended before the disturbance's onset
        return np.nan if v is None else np.mean(v)

    return {"att": mean(m["rms_attitude_error_after_onset_rad"]),
            "att_all": np.mean(m["rms_attitude_error_rad"]),
            "pos": mean(m["rms_position_error_after_onset_m"]),
            "pos_all": np.mean(m["rms_position_error_m"]),
            "tau": np.mean(m["rms_torque_Nm"]), "dtau": np.mean(m["rms_torque_rate_Nm_per_s"]),
            "switches": len(s["switches"]), "tube_s": np.mean(s["time_in_tube_s"]),
            "first_tube": min(to_tube) if to_tube else np.nan,
            "qp_share": sv["qp"] / sv["solves"] if sv["solves"] else 0.0,
            "active_share": m["active_bound_steps"] / steps, "qp": sv["qp"],
            "solves": sv["solves"], "fallbacks": sv["fallbacks"],
            "projected": sv["tube_inputs_projected"],
            "violations": m["constraint_violations"],
            "lost": sum(not c["kept"] for c in s["control"]),
            "formation": m["formation_rms_error_m"], "cv": m["inter_agent_distance_cv"],
            "late_att_max": max(float(np.max(np.abs(_att_err(tr, i)[late]))) for i in range(n))}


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
    ft = base["fault"][0]
    params = QuadrotorParams(**{k: base["plant"][k] for k in ("m", "Ixx", "Iyy", "Izz", "l",
                                                               "C", "t_max", "g")})
    limit = fault_trim_limit(params, torque_bounds(params))[ft["rotor"]]
    out = {"scenario": scenario, "agent": ft["agent"], "rotor": ft["rotor"],
           "t_start": ft["t_start"], "duration_s": base["duration"],
           "eta_limit": limit["eta_min"], "binding": limit["binding"], "controllers": []}
    for ctl, extra, label in controllers:
        tried, survived = [], None
        # a run that ends before the fault starts tests nothing: no runs
        for eta in etas if base["duration"] > ft["t_start"] else ():
            sc = load_scenario(scenario, {**({} if duration is None else {"duration": duration}),
                                          **extra, "fault": [{**ft, "eta": eta}]})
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

    c, dt = sc["controller"], sc["dt"]
    params = QuadrotorParams()
    tau = torque_bounds(params)
    du = np.array(c["du_max"])
    Q = np.diag([c["q_angle"]] * 3 + [c["q_rate"]] * 3)
    gn = GaussNewtonMPC(params.inertia, dt, c["Np"], c["Nc"], Q, c["r_rate"] * np.eye(3),
                        -tau, tau, -du, du)
    x = np.array([np.radians(20), -np.radians(20), np.radians(20), 0.0, 0.0, 0.3])
    # The first (cold) solve with the paper's fixed step alpha = 0.2, for comparison.
    fixed = GaussNewtonMPC(params.inertia, dt, c["Np"], c["Nc"], Q, c["r_rate"] * np.eye(3),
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


def _fmt(st: dict, digits: str = ".3g") -> str:
    return (f"{st['mean']:{digits}} (95 % CI {st['low']:{digits}} .. {st['high']:{digits}}, "
            f"n = {st['n']})")


def _claim(cid, statement, figs, measured, holds, st, quantity, scenarios, threshold, reason):
    return {"id": cid, "statement": statement, "holds": bool(holds), "measured": measured,
            "quantity": quantity, "mean": st["mean"], "ci95": [st["low"], st["high"]],
            "n_seeds": st["n"], "scenarios": scenarios,
            "threshold": {"value": threshold, "reason": reason}, "figures": figs}


def _tradeoff(runs: dict, sweep: dict) -> str:
    """Where the hybrid's (effort, error) points lie against the straight line between
    MPC only and tube only (a mix of the two ends would lie on it)."""
    (e0, a0), (e1, a1) = ((_ci(runs[k]["seeds"]["dtau"])["mean"],
                           _ci(runs[k]["seeds"]["att"])["mean"]) for k in ("noise_mpc",
                                                                           "noise_tube"))
    below = []
    for eps, v in sweep.items():
        e, a = _ci(v["dtau"])["mean"], _ci(v["att"])["mean"]
        chord = a0 + (a1 - a0) * (e - e0) / (e1 - e0) if e1 != e0 else a0
        below.append((eps, a < chord, 100 * (1 - a / chord)))
    better = [f"{eps:g}" for eps, b, _ in below if b]
    return ("against the MPC-tube chord at equal effort the hybrid is "
            + ", ".join(f"{d:+.1f} % (eps {eps:g})" for eps, _, d in below)
            + (f": below the chord (a better trade-off than mixing the ends) for eps in "
               f"{{{', '.join(better)}}}" if better else ": never below the chord"))


def _claims(runs: dict, figs: dict, sweep: dict, envelope: dict) -> list[dict]:
    S = {k: v["seeds"] for k, v in runs.items() if k != "nmpc"}
    sc = runs["noise"]["sc"]
    nm = runs["nmpc"]
    t_noise = sc["disturbance"]["noise_start"]
    out = []
    st = _ci(S["nominal"]["pos_all"])
    out.append(_claim(
        "C1", "nominal tracking: each agent tracks its slot on the circle",
        [figs["fig1"], figs["fig5"]], f"mean RMS slot error {_fmt(st)} m "
        "(paper-nominal has no noise: its seeds are identical runs)", st["high"] < 0.1, st,
        "RMS slot error, mean over agents [m]", ["paper-nominal"], 0.1,
        "the paper shows the slots tracked without visible error at the 1.4-2 m spacing; "
        "0.1 m is 5-7 % of it"))
    st = _ci(S["nominal"]["late_att_max"])
    out.append(_claim(
        "C2", "the attitude error converges (nominal)", [figs["fig2"]],
        f"max abs(e_Theta) over the last 10 s {_fmt(st)} rad", st["high"] < 1e-3, st,
        "max abs(e_Theta) over the last 10 s [rad]", ["paper-nominal"], 1e-3,
        "the paper: the attitude error converges to zero (Fig. 2); 1e-3 rad (0.06 deg) is "
        "below what its figure resolves"))
    bound_runs = ("maneuver", "maneuver_mpc", "maneuver_tube", "fault", "noise", "noise_mpc")
    viol = sum(S[k]["violations"] for k in bound_runs)
    st = _ci(viol)
    share = "; ".join(f"{k} {_ci(S[k]['qp_share'])['mean']:.1%} / "
                      f"{_ci(S[k]['active_share'])['mean']:.1%}"
                      for k in ("maneuver", "maneuver_mpc", "maneuver_tube", "fault"))
    out.append(_claim(
        "C3", "inputs never leave the hard bounds on tau and d tau, also where the bounds "
        "bind", [figs["fig3"], figs["fig14"], figs["fig13"]],
        f"commanded-torque and rate violations per seed over {len(bound_runs)} runs "
        f"{_fmt(st)}; where the bounds bind (share of agent-steps solving a constrained QP / "
        f"with a command on a bound): {share}", st["high"] == 0 and st["low"] == 0, st,
        "bound violations per seed, summed over the runs", ["paper-maneuver", "paper-fault",
                                                            "paper-noise"], 0,
        "the paper: the hard bounds hold at every step (what the MPC's constraints "
        "guarantee); tested where they are active (paper-maneuver, paper-fault)"))
    fb_runs = ("maneuver", "maneuver_mpc", "maneuver_tube", "fault", "noise", "noise_mpc",
               "noise_tube")
    fb = sum(S[k]["fallbacks"] for k in fb_runs)
    st = _ci(fb)
    per = ", ".join(f"{k} {int(S[k]['fallbacks'].sum())} of {int(S[k]['qp'].sum())} QPs"
                    for k in fb_runs)
    out.append(_claim(
        "C4", "the optimiser converges at every step: no QP fallback in the closed loops; the "
        "Gauss-Newton NMPC descends with the Armijo condition met at every iteration",
        [figs["fig4"], figs["fig14"]],
        f"fallbacks per seed {_fmt(st)} (all seeds: {per}); NMPC: Armijo met in "
        f"{sum(nm['armijo'])}/{len(nm['armijo'])} steps, {np.mean(nm['iterations']):.2f} "
        f"iterations per step (max {max(nm['iterations'])})",
        st["high"] == 0 and all(nm["armijo"]), st, "QP fallbacks per seed, summed over the runs",
        ["paper-maneuver", "paper-fault", "paper-noise"], 0,
        "the paper: the optimiser converges at every step; a fallback is a step where it "
        "did not"))
    red = 1 - S["noise"]["att"] / S["noise_mpc"]["att"]
    st = _ci(red)
    first = S["noise"]["first_tube"]
    switched = ~np.isnan(first)
    after = bool(switched.any()) and bool(np.all(first[switched] >= t_noise))
    tube_red = _ci(1 - S["noise_tube"]["att"] / S["noise_mpc"]["att"])
    exact = _ci(1 - S["noise_exact"]["att"] / S["noise_mpc"]["att"])
    exit_ = _ci(1 - S["noise_dwell_exit"]["att"] / S["noise_mpc"]["att"])
    eff = {k: _ci(S[k]["dtau"])["mean"] / _ci(S["noise_mpc"]["dtau"])["mean"] - 1
           for k in ("noise", "noise_tube", "noise_exact", "noise_dwell_exit")}
    out.append(_claim(
        "C5", "under noise the guard switches to TUBE after the noise starts and the attitude "
        "error falls below the MPC-only run's", [figs["fig6"], figs["fig9"], figs["fig10"],
                                                 figs["fig12"]],
        f"RMS attitude error after the onset, hybrid vs MPC only: {100 * st['mean']:.1f} % "
        f"lower (95 % CI {100 * st['low']:.1f} .. {100 * st['high']:.1f} %, n = {st['n']}); "
        f"first switch to TUBE in {int(switched.sum())}/{len(first)} seeds, all at or after "
        f"the noise onset ({t_noise:g} s): {after}; tube only {100 * tube_red['mean']:.1f} % "
        f"lower, exact switching {100 * exact['mean']:.1f} % lower ("
        f"{_ci(S['noise_exact']['switches'])['mean']:.0f} switches vs "
        f"{_ci(S['noise']['switches'])['mean']:.0f}), dwell on TUBE -> MPC only "
        f"{100 * exit_['mean']:.1f} % lower; RMS torque rate vs MPC only: hybrid "
        f"{100 * eff['noise']:+.0f} %, tube {100 * eff['noise_tube']:+.0f} %, exact "
        f"{100 * eff['noise_exact']:+.0f} %, dwell on TUBE -> MPC only "
        f"{100 * eff['noise_dwell_exit']:+.0f} %; {_tradeoff(runs, sweep)}",
        after and st["low"] > 0, st, "relative reduction of the RMS attitude error after the "
        "onset, 1 - hybrid / MPC only (paired by seed)", ["paper-noise"], 0,
        "the paper claims a lower attitude error with the hybrid than with the MPC alone and "
        "gives no size: the reduction must be > 0 with its 95 % CI above 0"))
    st = _ci(S["noise"]["formation"])
    out.append(_claim(
        "C6", "formation tracking under noise holds", [figs["fig7"], figs["fig8"]],
        f"formation RMS error {_fmt(st)} m", st["high"] < 0.2, st,
        "formation RMS error over neighbour pairs [m]", ["paper-noise"], 0.2,
        "the paper: the formation is kept under noise and disturbance (Fig. 7); 0.2 m is "
        "10-14 % of the 1.4-2 m spacing"))
    diff = S["noise_pid_att"]["pos"] - S["noise"]["pos"]
    st = _ci(diff)
    casc = _ci(S["noise_pid"]["pos"] - S["noise"]["pos"])
    out.append(_claim(
        "C7", "the hybrid controller tracks better than PID under disturbance",
        [figs["fig11"]],
        f"like for like (same consensus law and graph, attitude PID with the tube's P and D "
        f"gains): RMS position error after the onset PID - hybrid {_fmt(st)} m (hybrid "
        f"{_ci(S['noise']['pos'])['mean']:.4f} m, PID {_ci(S['noise_pid_att']['pos'])['mean']:.4f}"
        f" m); second comparison, whole PID cascade (own position PID with integral, no "
        f"graph): PID - hybrid {_fmt(casc)} m", st["low"] > 0, st,
        "RMS position error after the onset, PID minus hybrid (paired by seed) [m]",
        ["paper-noise"], 0, "the paper: the hybrid tracks better than PID under disturbance "
        "(Fig. 11); measured with the same outer loop, information structure and attitude "
        "bandwidth, the difference must be > 0 with its CI above 0"))
    cv = np.maximum(S["nominal"]["cv"], S["noise"]["cv"])
    st = _ci(cv)
    out.append(_claim(
        "C8", "inter-agent distances stay nearly uniform", [figs["fig15"], figs["fig7"]],
        f"max coefficient of variation over neighbour pairs (worse of nominal and noise) "
        f"{_fmt(st, '.4f')}", st["high"] < 0.05, st,
        "max CV of the neighbour distances, worse of paper-nominal and paper-noise",
        ["paper-nominal", "paper-noise"], 0.05,
        "the paper: the distances between agents stay nearly uniform; 5 % of the spacing"))
    return out


_NOTES = [
    (f"Every number is a mean over {len(SEEDS)} seeds (1-{SEEDS[-1]}) with its 95 % confidence "
     "interval of the mean (Student t), each seed one independent copy of the formation in "
     "one fleet run. RMS errors are taken after the disturbance onset (whole-run values in "
     "the runs table)."),
    ("Baselines: tube-MPC alone; the paper's exact switching (no hysteresis, no dwell); the "
     "fair PID: the same consensus outer loop and leader-follower graph with an attitude PID "
     "whose P and D gains per axis equal the tube's ancillary LQR feedback K (kp = -K_angle = "
     "I omega^2, kd = -K_rate = 2 zeta omega I: omega = 30.7 rad/s, zeta = 1.69 on roll and "
     "pitch), so its dominant closed-loop pole is the tube's (-10.0 rad/s; the discrete "
     "A + B K has -10.01 rad/s); the whole PID cascade (own position PID with integral, "
     "each follower fed its slot directly) is kept as a second, labelled comparison."),
    ("The dwell acts on both edges (MPC -> TUBE and TUBE -> MPC), as in the scenarios; "
     "the run noise_dwell_exit keeps it on TUBE -> MPC only (`controller.dwell_edges = "
     "\"to-mpc\"`: the tube engages as soon as the guard fires), for comparison."),
    ("Offset-free attitude control (`controller.offset_free`) is off in every study run: "
     "the paper's MPC and tube have no disturbance estimate."),
    ("paper-maneuver's gust lies outside the tube's W (`disturbance.tube_noise_bound`, "
     "whose yaw part cannot grow without emptying the tightened bounds), so the tube's "
     "invariance is not guaranteed there: its fallbacks count against C4."),
    ("The guard threshold eps is set at the scale of the attitude error the primary MPC leaves "
     "under this noise; the eps sweep (Fig. 12, eps_sweep.json) shows error and effort "
     "against it."),
]


def _fault_note(runs: dict, env: dict) -> str:
    """What paper-fault's hybrid run did, and why (from the run and the trim limit)."""
    sc, s = runs["fault"]["sc"], runs["fault"]["summary"]
    ft = sc["fault"][0]
    lost = "; ".join(f"agent {c['agent']} lost control at t = {c['lost_at_s']:.4g} s "
                     f"({c['reason']})" for c in s["control"] if not c["kept"])
    return (f"paper-fault keeps its honest outcome ({s['status']}): from t = "
            f"{ft['t_start']:g} s rotor {ft['rotor']} of agent {ft['agent']} gives "
            f"{ft['eta']:.0%} of its thrust, below the analytic trim limit eta = "
            f"{env['eta_limit']:.3f} (set by the {env['binding']} bound, Fig. 13): holding "
            f"roll, pitch and yaw needs more yaw torque than the bound, so no controller "
            f"within the bounds can; {lost or 'no agent lost control'}.")


def _intro(runs: dict) -> str:
    sc = runs["noise"]["sc"]
    return ("Runs: paper-nominal, paper-noise (hybrid, MPC only, tube only, exact switching, "
            "dwell on TUBE -> MPC only, attitude PID with matched gains, PID cascade), "
            "paper-maneuver (bounds active: hybrid, MPC, tube) and paper-fault, each over "
            f"{len(SEEDS)} seeds, {sc['duration']:g} s at dt = {sc['dt']} s, 4 agents on the "
            "paper's graph; an eps sweep and a fault envelope. Each claim is a measured number "
            "with its 95 % confidence interval and whether it holds, as it came out.")


def _results(runs: dict) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the runs' results table (means over the seeds)."""
    rows = []
    for key, r in ((k, v) for k, v in runs.items() if k != "nmpc"):
        S = r["seeds"]

        def m(q, d=".3g"):
            return f"{_ci(S[q])['mean']:{d}}"

        lost = int(np.count_nonzero(S["lost"]))
        rows.append([key, r["sc"]["name"], r["label"], m("pos", ".4f"), m("pos_all", ".4f"),
                     m("att"), m("att_all"), m("tau"), m("dtau"), m("switches", ".1f"),
                     m("tube_s", ".2f"), f"{_ci(S['qp_share'])['mean']:.1%}",
                     f"{_ci(S['active_share'])['mean']:.1%}", str(int(S["fallbacks"].sum())),
                     str(int(S["violations"].sum())), f"{lost}/{len(S['lost'])}"])
    return ["run", "scenario", "controller", "RMS pos. after onset [m]", "RMS pos. whole [m]",
            "RMS att. after onset [rad]", "RMS att. whole [rad]", "RMS torque [N m]",
            "RMS torque rate [N m/s]", "switches", "time in TUBE [s]", "QP share",
            "on a bound", "fallbacks (all seeds)", "violations (all seeds)",
            "seeds losing control"], rows


def _envelope_rows(env: dict) -> tuple[list[str], list[list[str]]]:
    rows = [[c["label"], "-" if c["eta_survived"] is None else f"{c['eta_survived']:g}",
             ", ".join(f"{r['eta']:g}: " + ("ok" if r["status"] != "lost-control" else
                                            f"lost at {r['lost_at_s']:.4g} s ({r['reason']})")
                       for r in c["runs"])] for c in env["controllers"]]
    return ["controller", "smallest eta survived", "runs"], rows


def _sweep_rows(sweep: dict) -> tuple[list[str], list[list[str]]]:
    rows = [[f"{e:g}", _fmt(_ci(v["att"])), _fmt(_ci(v["dtau"])),
             f"{_ci(v['switches'])['mean']:.1f}", f"{_ci(v['tube_s'])['mean']:.2f}"]
            for e, v in sweep.items()]
    return ["eps [rad]", "RMS att. after onset [rad]", "RMS torque rate [N m/s]",
            "switches", "time in TUBE per agent [s]"], rows


def _md_table(header, rows) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|---" * len(header) + "|",
            *("| " + " | ".join(str(c).replace("|", "/") for c in r) + " |" for r in rows)]


def _switched_loop_note() -> str:
    """One line on the stability of the MPC <-> tube switching (`hycosim stability --attitude`)."""
    from automaton.exceptions import ParameterError
    from studies.stability_report import attitude_analysis

    cmd = "`hycosim stability --attitude paper-noise`"
    try:
        return f"- Switched attitude loop ({cmd}): {attitude_analysis('paper-noise')['statement']}"
    except ParameterError as exc:  # cvxpy (the `lmi` extra) missing
        return f"- Switched attitude loop: run {cmd} for its stability ({exc})."


def _report(runs: dict, claims: list[dict], sweep: dict, env: dict) -> str:
    lines = ["# The paper study, reproduced and measured", "", _intro(runs), "",
             "| claim | holds | measured | threshold | figures |", "|---|---|---|---|---|"]
    for c in claims:
        figs = ", ".join(f"[{Path(p).name}]({p})" for p in c["figures"])
        cells = [f"**{c['id']}** {c['statement']}", "yes" if c["holds"] else "**no**",
                 c["measured"], f"{c['threshold']['value']:g}: {c['threshold']['reason']}",
                 figs]
        lines.append("| " + " | ".join(x.replace("|", "/") for x in cells) + " |")
    lines += ["", "## C5 beside its trade-off: the eps sweep (hybrid, paper-noise)", "",
              *_md_table(*_sweep_rows(sweep)), "",
              "## Fault envelope (paper-fault, agent "
              f"{env['agent']} rotor {env['rotor']}, analytic trim limit eta = "
              f"{env['eta_limit']:.4f}, set by the {env['binding']} bound)", "",
              *_md_table(*_envelope_rows(env)), "", "## Runs (means over the seeds)", "",
              *_md_table(*_results(runs)), "", "## Notes", "",
              *(f"- {n}" for n in _NOTES), f"- {_fault_note(runs, env)}",
              _switched_loop_note(), ""]
    lines += [f"![{c['id']}]({p})" for c in claims for p in c["figures"][:1]]
    return "\n".join(lines) + "\n"


def _html_report(out: Path, runs: dict, claims: list[dict], sweep: dict, env: dict) -> Path:
    """``report.html``: the claims beside their figures, the noisy run's animation
    (``animation.gif``, small and at 6 frames/s so that it costs about 2 s), the eps sweep,
    the fault envelope and the runs' parameters and results, on one self-contained page."""
    from studies.animate import animate_run
    from studies.paper.html_report import table, write_page

    animation = animate_run(out / "runs" / "noise", out / "animation.gif", fps=6, speed=2.0,
                            dpi=70, scenario=runs["noise"]["sc"]).path
    params = []
    for key, r in ((k, v) for k, v in runs.items() if k != "nmpc"):
        sc, s = r["sc"], r["summary"]
        c, d, f = sc["controller"], sc["disturbance"], sc["formation"]
        params.append([key, sc["name"], s["controller"], f"{SEEDS[0]}-{SEEDS[-1]}",
                       f"{sc['duration']:g}", sc["dt"], f"{f['agents']} ({f['topology']})",
                       f"{f['k1']:g}, {f['k2']:g}",
                       f"{d['noise_sigma']} from {d['noise_start']:g} s",
                       f"{d['sine_amplitude']} at {d['sine_frequency']} Hz",
                       f"{d['constant']} from {d['constant_start']:g} s",
                       f"{c['Np']} / {c['Nc']}",
                       f"{c['eps']:g}, {c['hysteresis']:g}, {c['dwell']:g} s", len(sc["fault"])])
    nm = runs["nmpc"]
    params.append(["nmpc (Fig. 4)", "paper-nominal", "Gauss-Newton NMPC", "-",
                   f"{(len(nm['states']) - 1) * nm['dt']:g}", nm["dt"],
                   "1 (attitude error model)", "-", "-", "-", "-", "-", "-", 0])
    header = ["run", "scenario", "controller", "seeds", "duration [s]", "dt [s]", "agents",
              "k1, k2", "noise sigma [rad/s^2]", "gust [rad/s^2]", "disturbance [m/s^2]",
              "Np / Nc", "eps [rad], hysteresis [rad], dwell", "faults"]
    notes = "".join(f"<li>{html.escape(n.replace('`', ''))}</li>"
                    for n in (*_NOTES, _fault_note(runs, env)))
    caption = ("paper-noise, hybrid controller: each quadrotor drawn with its attitude and "
               "coloured by its mode (MPC / TUBE), its trail, its slot (hollow circle), the "
               "graph edges and the leader's reference; switches listed as they happen.")
    return write_page(out / "report.html", "The paper study, reproduced and measured",
                      _intro(runs), claims, out,
                      [("The eps sweep (hybrid, paper-noise)", table(*_sweep_rows(sweep))),
                       (f"Fault envelope (analytic trim limit eta = {env['eta_limit']:.4f})",
                        table(*_envelope_rows(env))),
                       ("Runs: parameters", table(header, params)),
                       ("Runs: results (means over the seeds)", table(*_results(runs))),
                       ("Notes", f"<ul>{notes}</ul>")], (animation, caption))
