"""``hycosim study paper``: the paper's Figs. 1-11 and claims C1-C8, measured.

Runs ``paper-nominal`` with the hybrid controller, and ``paper-noise`` with
the hybrid controller, the primary MPC alone and the PID baseline (same
seed), then writes one PNG per figure, ``claims.json`` and ``REPORT.md``:
for each claim the figure, the number and whether it holds, as it comes out;
and ``report.html``, the same on one self-contained page with the noisy run's
animation (``animation.gif``).
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from studies.figures import (_save, attitude_error_plot, mark_switches, plt, torque_plot,
                             xy_plot)

__all__ = ["register", "run_study"]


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
STUDY_FILES = ("runs", "figures", "claims.json", "REPORT.md")


def run_study(out: Path, duration: float | None = None, force: bool = False) -> list[dict]:
    """Run the study into ``out`` (locked, committed atomically; see studies.output)."""
    from studies.output import OutputDir

    with OutputDir(out, STUDY_FILES, force=force, last="REPORT.md") as od:
        return _run_study(od.staging, duration)


def _run_study(out: Path, duration: float | None) -> list[dict]:
    from automaton.exceptions import SimulationError
    from studies.output import write_json
    from studies.run import save_run, simulate_scenario
    from studies.scenario import load_scenario

    over = {} if duration is None else {"duration": duration}
    runs = {}
    for key, scen, ctl in (("nominal", "paper-nominal", "hybrid"),
                           ("noise", "paper-noise", "hybrid"), ("noise_mpc", "paper-noise", "mpc"),
                           ("noise_pid", "paper-noise", "pid"),
                           ("noise_pid_att", "paper-noise", "pid-attitude")):
        sc = load_scenario(scen, over)
        tr, summ, info = simulate_scenario(sc, ctl, progress=False)
        if summ["status"] == "failed":
            raise SimulationError(f"the study's {key} run failed: {summ['error']['message']}")
        save_run(out / "runs" / key, tr, summ, info, figures=False)
        runs[key] = (sc, tr, summ, info)
    runs["nmpc"] = _nmpc_run(runs["nominal"][0])
    figs = _figures(out / "figures", runs)
    claims = _claims(runs, figs)
    write_json(out / "claims.json", claims)
    (out / "REPORT.md").write_text(_report(runs, claims))
    _html_report(out, runs, claims)
    return claims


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


def _att_err(tr, i):
    return tr[f"agent{i}.state"][:, 6:9] - tr[f"agent{i}.attitude_ref"]


def _figures(folder: Path, runs: dict) -> dict:
    P = plt()
    f = {}
    sc, tr, s, _ = runs["nominal"]
    n = s["agents"]
    fig, axs = P.subplots(1, 2, figsize=(11, 4.5))
    r = tr["reference"]
    x = tr["agent0.state"]
    axs[0].plot(r[:, 0], r[:, 1], "k--", label="reference")
    axs[0].plot(x[:, 0], x[:, 1], label="agent 0 (leader)")
    axs[0].set_xlabel("x [m]"), axs[0].set_ylabel("y [m]"), axs[0].set_aspect("equal", "datalim")
    axs[0].legend(fontsize=8), axs[0].grid(alpha=0.3), axs[0].set_title("Fig. 1: nominal tracking")
    for k, lab in enumerate("xyz"):
        axs[1].plot(tr.t, x[:, k] - r[:, k], label=f"{lab} - {lab}_ref")
    axs[1].set_xlabel("t [s]"), axs[1].set_ylabel("position error [m]"), axs[1].grid(alpha=0.3)
    axs[1].legend(fontsize=8), axs[1].set_title("leader position error")
    f["fig1"] = _save(fig, folder / "fig01_nominal_tracking.png")
    fig, ax = P.subplots(figsize=(8, 3.5))
    attitude_error_plot(ax, tr, 0, s)
    ax.legend(fontsize=8), ax.set_title("Fig. 2: attitude error, agent 0, nominal")
    f["fig2"] = _save(fig, folder / "fig02_attitude_error.png")
    fig, axs = P.subplots(3, 1, figsize=(8, 6), sharex=True)
    torque_plot(axs, runs["noise"][1], 0, runs["noise"][2], label="noise / hybrid")
    torque_plot(axs, tr, 0, s, label="nominal", bounds=False)
    axs[0].set_title("Fig. 3: applied torques of agent 0 and the hard bounds")
    f["fig3"] = _save(fig, folder / "fig03_control_bounds.png")
    nm = runs["nmpc"]
    fig, axs = P.subplots(1, 2, figsize=(11, 4))
    f_star = min(min(nm["histories"][0]), min(nm["fixed_step_history"]))
    for h, lab in ((nm["histories"][0], "Armijo line search (c1 = 1e-4)"),
                   (nm["fixed_step_history"], "fixed step alpha = 0.2 (paper)")):
        h = np.array(h)
        axs[0].semilogy(np.arange(len(h)), h - f_star + 1e-6, "o-", ms=3, label=lab)
    axs[0].set_xlabel("Gauss-Newton iteration"), axs[0].set_ylabel("f - f* (+1e-6)")
    axs[0].set_title("Fig. 4: first solve, cost per iteration (NMPC with gyroscopic terms)",
                     fontsize=9)
    axs[0].legend(fontsize=7), axs[0].grid(alpha=0.3)
    tt = np.arange(len(nm["states"])) * nm["dt"]
    for j, lab in enumerate(("e_phi", "e_theta", "e_psi")):
        axs[1].plot(tt, np.degrees(nm["states"][:, j]), label=lab)
    ax2 = axs[1].twinx()
    ax2.step(tt[:-1], nm["iterations"], where="post", color="k", lw=0.8, label="iterations")
    ax2.set_ylabel("GN iterations per step")
    axs[1].set_xlabel("t [s]"), axs[1].set_ylabel("attitude error [deg]")
    axs[1].set_title("NMPC closed loop from 20 deg errors", fontsize=9)
    axs[1].legend(fontsize=7, loc="center right"), axs[1].grid(alpha=0.3)
    f["fig4"] = _save(fig, folder / "fig04_optimiser.png")
    fig, ax = P.subplots(figsize=(6, 5))
    xy_plot(ax, tr, n, "Fig. 5: formation, nominal")
    f["fig5"] = _save(fig, folder / "fig05_formation_nominal.png")
    sc2, tr2, s2, _ = runs["noise"]
    fig, ax = P.subplots(figsize=(8, 3.5))
    attitude_error_plot(ax, tr2, 0, s2)
    mark_switches(ax, s2, 0)
    ax.axvline(sc2["disturbance"]["noise_start"], color="r", lw=1, label="noise starts")
    ax.legend(fontsize=7, ncol=3), ax.set_title("Fig. 6: attitude error under noise, agent 0, "
                                                "hybrid (switches dotted)")
    f["fig6"] = _save(fig, folder / "fig06_noise_attitude_error.png")
    fig, ax = P.subplots(figsize=(6, 5))
    xy_plot(ax, tr2, n, "Fig. 7: formation under noise and disturbance (hybrid)")
    f["fig7"] = _save(fig, folder / "fig07_formation_noise.png")
    fig, ax = P.subplots(figsize=(6, 5))
    e = _att_err(tr2, 0)
    de = np.gradient(e[:, 0], tr2.t)
    mode = tr2["agent0.mode"]
    for m, lab, col in ((0, "MPC", "C0"), (1, "TUBE", "C3")):
        k = mode == m
        ax.plot(np.degrees(e[k, 0]), np.degrees(de[k]), ".", ms=1.5, color=col, label=lab)
    ax.set_xlabel("e_phi [deg]"), ax.set_ylabel("de_phi/dt [deg/s]"), ax.grid(alpha=0.3)
    ax.legend(markerscale=6, fontsize=8)
    ax.set_title("Fig. 8: phase portrait, agent 0 roll, under noise")
    f["fig8"] = _save(fig, folder / "fig08_phase_portrait.png")
    _, tr3, s3, _ = runs["noise_mpc"]
    fig, ax = P.subplots(figsize=(8, 3.5))
    ax.plot(tr3.t, np.degrees(np.abs(_att_err(tr3, 1)).max(axis=1)), lw=0.7, label="MPC only")
    ax.plot(tr2.t, np.degrees(np.abs(_att_err(tr2, 1)).max(axis=1)), lw=0.7, label="hybrid")
    ax.axhline(np.degrees(sc2["controller"]["eps"]), color="k", ls="--", lw=0.8,
               label="guard threshold eps")
    mark_switches(ax, s2, 1)
    ax.set_xlabel("t [s]"), ax.set_ylabel("||e_Theta||_inf [deg]"), ax.grid(alpha=0.3)
    ax.legend(fontsize=7), ax.set_title("Fig. 9: MPC against hybrid under noise, agent 1")
    f["fig9"] = _save(fig, folder / "fig09_mpc_vs_hybrid.png")
    fig, ax = P.subplots(figsize=(7, 3.5))
    w = 0.38
    idx = np.arange(n)
    ax.bar(idx - w / 2, np.degrees(s3["metrics"]["rms_attitude_error_rad"]), w, label="MPC only")
    ax.bar(idx + w / 2, np.degrees(s2["metrics"]["rms_attitude_error_rad"]), w, label="hybrid")
    ax.set_xticks(idx, [f"agent {i}" for i in idx]), ax.set_ylabel("RMS attitude error [deg]")
    ax.legend(fontsize=8), ax.set_title("Fig. 10: error reduction under noise (same seed)")
    f["fig10"] = _save(fig, folder / "fig10_error_reduction.png")
    _, tr4, s4, _ = runs["noise_pid"]
    fig, ax = P.subplots(figsize=(8, 3.5))
    tr5 = runs["noise_pid_att"][1]
    for trx, lab in ((tr2, "hybrid (consensus law + hybrid attitude)"),
                     (tr4, "PID cascade (position + attitude PID)"),
                     (tr5, "consensus law + attitude PID")):
        err = np.linalg.norm(trx["agent0.state"][:, :3] - trx["reference"][:, :3], axis=1)
        ax.plot(trx.t, err, lw=0.8, label=lab)
    ax.axvline(sc2["disturbance"]["constant_start"], color="r", lw=1, label="disturbance starts")
    ax.set_xlabel("t [s]"), ax.set_ylabel("leader position error [m]"), ax.grid(alpha=0.3)
    ax.legend(fontsize=8), ax.set_title("Fig. 11: hybrid against PID under disturbance")
    f["fig11"] = _save(fig, folder / "fig11_hybrid_vs_pid.png")
    return {k: str(v.relative_to(folder.parent)) for k, v in f.items()}


def _claims(runs: dict, figs: dict) -> list[dict]:
    sn, sh, sm, sp = (runs[k][2] for k in ("nominal", "noise", "noise_mpc", "noise_pid"))
    sc = runs["noise"][0]
    trn = runs["nominal"][1]
    late = trn.t >= trn.t[-1] - 10.0
    max_late = max(float(np.max(np.abs(_att_err(trn, i)[late]))) for i in range(sn["agents"]))
    first_tube = [s["t"] for s in sh["switches"] if s["to"] == "TUBE"]
    rms_h = float(np.mean(sh["metrics"]["rms_attitude_error_rad"]))
    rms_m = float(np.mean(sm["metrics"]["rms_attitude_error_rad"]))
    pos_h = float(np.mean(sh["metrics"]["rms_position_error_m"]))
    pos_p = float(np.mean(sp["metrics"]["rms_position_error_m"]))
    sa = runs["noise_pid_att"][2]
    pos_a = float(np.mean(sa["metrics"]["rms_position_error_m"]))
    att_a = float(np.mean(sa["metrics"]["rms_attitude_error_rad"]))
    viol = {k: runs[k][2]["metrics"]["constraint_violations"] for k in ("nominal", "noise",
                                                                           "noise_mpc")}
    fb = sum(runs[k][2]["solver"]["fallbacks"] for k in ("nominal", "noise", "noise_mpc"))
    nm = runs["nmpc"]

    def claim(cid, text, fig, measured, holds):
        return {"id": cid, "claim": text, "figures": fig, "measured": measured,
                "holds": bool(holds)}

    nom_rms = float(np.mean(sn["metrics"]["rms_position_error_m"]))
    return [
        claim("C1", "nominal tracking: each agent tracks its slot on the circle (RMS < 0.1 m)",
              [figs["fig1"], figs["fig5"]], f"mean RMS position error {nom_rms:.4f} m",
              nom_rms < 0.1),
        claim("C2", "the attitude error converges (nominal; max abs(e_Theta) over the last 10 s "
              "< 1e-3 rad)", [figs["fig2"]],
              f"max abs(e_Theta) over the last 10 s {max_late:.2e} rad",
              max_late < 1e-3),
        claim("C3", "inputs never leave the hard bounds on tau and d tau", [figs["fig3"]],
              f"constraint violations {viol}", all(v == 0 for v in viol.values())),
        claim("C4", "the optimiser converges at every step: no QP fallback in the closed "
              "loops; the Gauss-Newton NMPC descends with the Armijo condition met at every "
              "iteration", [figs["fig4"]],
              f"{fb} fallbacks in {sum(s['solver']['solves'] for s in (sn, sh, sm))} solves, "
              f"of which {sum(s['solver']['qp'] for s in (sn, sh, sm))} constrained QPs; NMPC: "
              f"Armijo met in "
              f"{sum(nm['armijo'])}/{len(nm['armijo'])} steps, "
              f"{np.mean(nm['iterations']):.2f} iterations per step on average (max "
              f"{max(nm['iterations'])}), median {np.median(nm['time_us']) / 1e3:.1f} ms per solve",
              fb == 0 and all(nm["armijo"])),
        claim("C5", "under noise the guard switches to TUBE after the noise starts and the "
              "attitude error falls below the MPC-only run's", [figs["fig6"], figs["fig9"],
                                                                 figs["fig10"]],
              f"first switch to TUBE at t = {min(first_tube) if first_tube else None} s "
              f"(noise from {sc['disturbance']['noise_start']} s); mean RMS attitude error "
              f"hybrid {rms_h:.3e} rad vs MPC {rms_m:.3e} rad ({100 * (1 - rms_h / rms_m):.1f} "
              f"% lower)", bool(first_tube) and min(first_tube) >= sc["disturbance"][
                  "noise_start"] and rms_h < rms_m),
        claim("C6", "formation tracking under noise holds (formation RMS error < 0.2 m)",
              [figs["fig7"], figs["fig8"]],
              f"formation RMS error {sh['metrics']['formation_rms_error_m']:.4f} m",
              sh["metrics"]["formation_rms_error_m"] < 0.2),
        claim("C7", "the hybrid controller tracks better than PID under disturbance",
              [figs["fig11"]], f"mean RMS position error hybrid {pos_h:.4f} m vs PID cascade "
              f"{pos_p:.4f} m; with the same consensus outer loop and only the attitude loop "
              f"a PID: {pos_a:.4f} m (RMS attitude error hybrid {rms_h:.2e} vs attitude PID "
              f"{att_a:.2e} rad)", pos_h < pos_p),
        claim("C8", "inter-agent distances stay nearly uniform (max coefficient of variation "
              "over neighbour pairs < 0.05)", [figs["fig7"]],
              f"CV nominal {sn['metrics']['inter_agent_distance_cv']:.4f}, noise "
              f"{sh['metrics']['inter_agent_distance_cv']:.4f}",
              max(sn["metrics"]["inter_agent_distance_cv"],
                  sh["metrics"]["inter_agent_distance_cv"]) < 0.05),
    ]


_NOTES = [
    ("The outer loop of the MPC, tube and hybrid runs is the consensus law with k1 = 1, k2 = 2 "
     "(the gains of the stability check); the PID baseline tracks each slot with its own "
     "position PID (triple pole at -1.2 rad/s), which is a stiffer outer loop. C7 therefore "
     "compares whole cascades, not only attitude loops; the run `noise_pid_att` keeps the "
     "consensus law and swaps only the attitude controller for the PID, which separates the "
     "two effects."),
    ("The guard threshold eps is set at the scale of the attitude error the primary MPC leaves "
     "under this noise; see the scenario files in `studies/scenarios/`.")]


def _intro(sc: dict) -> str:
    return ("Runs: `paper-nominal` (hybrid) and `paper-noise` with the hybrid controller, the "
            "primary MPC alone, the PID baseline and the consensus law with an attitude PID, "
            f"same seed ({sc['seed']}), {sc['duration']:g} s at dt = {sc['dt']} s, 4 agents on "
            "the paper's graph. Each claim below is a number measured from those runs and "
            "whether it holds, as it came out.")


def _results(runs: dict) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the runs' results table."""
    rows = []
    for key, (_, _, s, _) in ((k, v) for k, v in runs.items() if k != "nmpc"):
        m = s["metrics"]
        rows.append([f"{key} ({s['controller']})",
                     str(np.round(m["rms_position_error_m"], 4).tolist()),
                     str(np.round(m["rms_attitude_error_rad"], 5).tolist()),
                     str(len(s["switches"])), str(np.round(s["time_in_tube_s"], 2).tolist()),
                     str(m["constraint_violations"]), f"{s['wall_time_s']:.2f}"])
    return ["run", "RMS position error [m]", "RMS attitude error [rad]", "switches",
            "time in TUBE [s]", "violations", "wall [s]"], rows


def _report(runs: dict, claims: list[dict]) -> str:
    lines = ["# The paper study, reproduced and measured", "", _intro(runs["noise"][0]), "",
             "| claim | holds | measured | figures |", "|---|---|---|---|"]
    for c in claims:
        figs = ", ".join(f"[{Path(p).name}]({p})" for p in c["figures"])
        cells = [f"**{c['id']}** {c['claim']}", "yes" if c["holds"] else "**no**",
                 c["measured"], figs]
        lines.append("| " + " | ".join(x.replace("|", "/") for x in cells) + " |")
    header, rows = _results(runs)
    lines += ["", "## Runs", "", "| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    lines += ["", "## Notes", "", *(f"- {n}" for n in _NOTES), ""]
    lines += [f"![{c['id']}]({p})" for c in claims for p in c["figures"][:1]]
    return "\n".join(lines) + "\n"


def _html_report(out: Path, runs: dict, claims: list[dict]) -> Path:
    """``report.html``: the claims beside their figures, the noisy run's animation
    (``animation.gif``, small and at 6 frames/s so that it costs about 2 s) and the runs'
    parameters and results, on one self-contained page."""
    from studies.animate import animate_run
    from studies.paper.html_report import table, write_page

    animation = animate_run(out / "runs" / "noise", out / "animation.gif", fps=6, speed=2.0,
                            dpi=70, scenario=runs["noise"][0]).path
    params = []
    for key, (sc, _, s, _) in ((k, v) for k, v in runs.items() if k != "nmpc"):
        c, d, f = sc["controller"], sc["disturbance"], sc["formation"]
        params.append([key, sc["name"], s["controller"], sc["seed"], f"{sc['duration']:g}",
                       sc["dt"], f"{f['agents']} ({f['topology']})", f"{f['k1']:g}, {f['k2']:g}",
                       f"{d['noise_sigma']} from {d['noise_start']:g} s",
                       f"{d['constant']} from {d['constant_start']:g} s",
                       f"{c['Np']} / {c['Nc']}",
                       f"{c['eps']:g}, {c['hysteresis']:g}, {c['dwell']:g} s", len(sc["fault"])])
    nm = runs["nmpc"]
    params.append(["nmpc (Fig. 4)", "paper-nominal", "Gauss-Newton NMPC", "-",
                   f"{(len(nm['states']) - 1) * nm['dt']:g}", nm["dt"],
                   "1 (attitude error model)", "-", "-", "-", "-", "-", 0])
    header = ["run", "scenario", "controller", "seed", "duration [s]", "dt [s]", "agents",
              "k1, k2", "noise sigma [rad/s^2]", "disturbance [m/s^2]", "Np / Nc",
              "eps [rad], hysteresis [rad], dwell", "faults"]
    notes = "".join(f"<li>{html.escape(n.replace('`', ''))}</li>" for n in _NOTES)
    caption = ("paper-noise, hybrid controller: each quadrotor drawn with its attitude and "
               "coloured by its mode (MPC / TUBE), its trail, its slot (hollow circle), the "
               "graph edges and the leader's reference; switches listed as they happen.")
    return write_page(out / "report.html", "The paper study, reproduced and measured",
                      _intro(runs["noise"][0]).replace("`", ""), claims, out,
                      [("Runs: parameters", table(header, params)),
                       ("Runs: results", table(*_results(runs))),
                       ("Notes", f"<ul>{notes}</ul>")], (animation, caption))
