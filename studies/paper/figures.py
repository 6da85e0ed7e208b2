"""The study's figures (Figs. 1-15) from its runs, one function per figure or group."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hycosim.studies.figures import _save, attitude_error_plot, plt, torque_plot, xy_plot

from .stats import _ci

#: Seeds of every multi-seed measurement (each claim is measured over all of them).
SEEDS = tuple(range(1, 21))

def _att_err(tr, i):
    return tr[f"agent{i}.state"][:, 6:9] - tr[f"agent{i}.attitude_ref"]


def _mode_strip(ax, tr, agents, t0=None) -> None:
    """MPC/TUBE per agent over time as a strip (TUBE filled)."""
    for k, i in enumerate(agents):
        mode = tr[f"agent{i}.mode"]
        ax.fill_between(tr.t, k, k + 0.8 * (mode == 1), step="post", color="C3", lw=0)
    ax.set_yticks([k + 0.4 for k in range(len(agents))], [f"agent {i}" for i in agents],
                  fontsize=7)
    ax.set_ylim(0, len(agents)), ax.set_xlabel("t [s]")
    ax.set_title("mode strip: red = TUBE, blank = MPC", fontsize=8)
    if t0 is not None:
        ax.axvline(t0, color="r", lw=1)


def _errorbars(ax, xs, stats, **kw):
    m = np.array([s["mean"] for s in stats])
    err = np.array([[s["mean"] - s["low"] for s in stats], [s["high"] - s["mean"] for s in stats]])
    return ax.errorbar(xs, m, yerr=err, capsize=3, **kw)


def _figures(folder: Path, runs: dict, envelope: dict) -> dict:
    P = plt()
    f = {}
    nom = runs["nominal"]
    tr, s = nom["trace"], nom["summary"]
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
    e = np.abs(_att_err(tr, 0))
    for k, name in enumerate(("phi", "theta", "psi")):
        zero = " (exactly 0; drawn at 1e-12)" if not e[:, k].any() else ""
        ax.semilogy(tr.t, np.maximum(e[:, k], 1e-12), lw=0.8, label=f"|e_{name}|{zero}")
    ax.axhline(1e-3, color="k", ls="--", lw=0.8, label="C2 threshold 1e-3 rad")
    ax.set_xlabel("t [s]"), ax.set_ylabel("|attitude error| [rad]"), ax.grid(alpha=0.3)
    ax.legend(fontsize=8), ax.set_title("Fig. 2: attitude error, agent 0, nominal (log scale)")
    f["fig2"] = _save(fig, folder / "fig02_attitude_error.png")
    fig, axs = P.subplots(3, 1, figsize=(8, 6), sharex=True)
    torque_plot(axs, runs["noise"]["trace"], 0, runs["noise"]["summary"], label="noise / hybrid")
    torque_plot(axs, tr, 0, s, label="nominal", bounds=False)
    axs[0].set_title("Fig. 3: applied torques of agent 0 and the hard bounds")
    f["fig3"] = _save(fig, folder / "fig03_control_bounds.png")
    nm = runs["nmpc"]
    fig, axs = P.subplots(1, 2, figsize=(11, 4))
    f_star = min(min(nm["histories"][0]), min(nm["fixed_step_history"]))
    from .runs import convergence_factor

    for h, lab in ((nm["histories"][0], "Armijo line search (c1 = 1e-4)"),
                   (nm["fixed_step_history"], "fixed step alpha = 0.2 (paper): measured "
                    f"factor {convergence_factor(nm['fixed_step_history']):.3f} per iteration "
                    "(linear)")):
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
    no = runs["noise"]
    sc2, tr2, s2 = no["sc"], no["trace"], no["summary"]
    t_noise = sc2.disturbance.noise_start
    fig, axs = P.subplots(2, 1, figsize=(8, 5), sharex=True, height_ratios=(3, 1.3))
    attitude_error_plot(axs[0], tr2, 0, s2)
    axs[0].axvline(t_noise, color="r", lw=1, label="noise starts")
    axs[0].legend(fontsize=7, ncol=4)
    axs[0].set_title("Fig. 6: attitude error under noise, agent 0, hybrid (seed 1)")
    _mode_strip(axs[1], tr2, range(n), t_noise)
    f["fig6"] = _save(fig, folder / "fig06_noise_attitude_error.png")
    fig, ax = P.subplots(figsize=(6, 5))
    xy_plot(ax, tr2, n, "Fig. 7: formation under noise and disturbance (hybrid)")
    _snapshots(ax, tr2, no["info"], n)
    f["fig7"] = _save(fig, folder / "fig07_formation_noise.png")
    fig, ax = P.subplots(figsize=(6, 5))
    e = _att_err(tr2, 0)
    # the error's rate from the measured roll rate less the reference's (backward difference)
    ref = tr2["agent0.attitude_ref"][:, 0]
    de = tr2["agent0.state"][:, 9] - np.concatenate([[0.0], np.diff(ref) / sc2.dt])
    mode = tr2["agent0.mode"]
    late = tr2.t >= t_noise
    for m, lab, col in ((0, "MPC", "C0"), (1, "TUBE", "C3")):
        k = (mode == m) & late
        ax.plot(np.degrees(e[k, 0]), np.degrees(de[k]), ".", ms=1.5, color=col, label=lab)
    ax.set_xlabel("e_phi [deg]")
    ax.set_ylabel("de_phi/dt = measured roll rate - reference rate [deg/s]", fontsize=8)
    ax.grid(alpha=0.3), ax.legend(markerscale=6, fontsize=8)
    ax.set_title(f"Fig. 8: phase portrait, agent 0 roll, hybrid, after t = {t_noise:g} s",
                 fontsize=9)
    f["fig8"] = _save(fig, folder / "fig08_phase_portrait.png")
    tr3 = runs["noise_mpc"]["trace"]
    c = sc2.controller["hybrid"]
    fig, axs = P.subplots(2, 1, figsize=(8, 5), sharex=True, height_ratios=(3, 0.8))
    ax = axs[0]
    ax.semilogy(tr3.t, np.abs(_att_err(tr3, 1)).max(axis=1), lw=0.6,
                label=runs["noise_mpc"]["label"])
    ax.semilogy(tr2.t, np.abs(_att_err(tr2, 1)).max(axis=1), lw=0.6, label="hybrid")
    ax.axhspan(c.eps - c.hysteresis, c.eps + c.hysteresis, color="k", alpha=0.15,
               label="eps +- hysteresis (MPC->TUBE above, TUBE->MPC below)")
    ax.axhline(c.eps, color="k", ls="--", lw=0.8, label="eps")
    for x_ in s2["switches"]:
        if x_["agent"] == 1:
            ax.plot(x_["t"], c.eps + (c.hysteresis if x_["to"] == "TUBE" else
                                         -c.hysteresis),
                    "^" if x_["to"] == "TUBE" else "v", ms=4,
                    color="C3" if x_["to"] == "TUBE" else "C0")
    ax.set_ylim(1e-5, None), ax.set_ylabel("||e_Theta||_inf [rad] (guard input)")
    ax.grid(alpha=0.3), ax.legend(fontsize=7, loc="lower right")
    ax.set_title("Fig. 9: the guard's input, MPC against hybrid under noise, agent 1 "
                 "(triangles: switches to TUBE ^ / MPC v)", fontsize=9)
    _mode_strip(axs[1], tr2, [1], t_noise)
    f["fig9"] = _save(fig, folder / "fig09_mpc_vs_hybrid.png")
    fig, ax = P.subplots(figsize=(8, 3.5))
    for k in ("noise", "noise_pid-attitude", "noise_pid"):
        trx = runs[k]["trace"]
        err = np.linalg.norm(trx["agent0.state"][:, :3] - trx["reference"][:, :3], axis=1)
        ax.plot(trx.t, err, lw=0.8, label=runs[k]["label"])
    ax.axvline(sc2.disturbance.constant_start, color="r", lw=1, label="disturbance starts")
    ax.set_xlabel("t [s]"), ax.set_ylabel("leader position error [m]"), ax.grid(alpha=0.3)
    ax.legend(fontsize=8), ax.set_title("Fig. 11: hybrid against PID under disturbance (seed 1)")
    f["fig11"] = _save(fig, folder / "fig11_hybrid_vs_pid.png")
    f["fig13"] = _envelope_figure(P, folder, envelope)
    f["fig14"] = _maneuver_figure(P, folder, runs["maneuver"])
    f["fig15"] = _distance_figure(P, folder, runs)
    return {k: str(v.relative_to(folder.parent)) for k, v in f.items()}


def _pairs(info) -> list[tuple[int, int]]:
    """The neighbour pairs of one copy of the formation (``info`` of a batch)."""
    return sorted({(min(i, j), max(i, j)) for i, j in info.base[0].edge_set()})


def _snapshots(ax, tr, info, n: int, count: int = 4) -> None:
    """Formation snapshots: agents (filled), their slots (reference + offset, hollow) and
    the graph edges between neighbours, at ``count`` instants."""
    off = info.base[1]
    for k in np.linspace(0, len(tr.t) - 1, count).astype(int):
        pos = np.array([tr[f"agent{i}.state"][k, :2] for i in range(n)])
        for i, j in _pairs(info):
            ax.plot(*pos[[i, j]].T, color="0.4", lw=0.7)
        ax.plot(*(tr["reference"][k, :2] + off[:, :2]).T, "o", mfc="none", mec="k", ms=7)
        ax.scatter(*pos.T, c=[f"C{i}" for i in range(n)], s=14, zorder=3)
        ax.annotate(f"t = {tr.t[k]:.0f} s", pos[0], fontsize=7, xytext=(4, 4),
                    textcoords="offset points")


def _distance_figure(P, folder: Path, runs: dict) -> Path:
    """C8: each neighbour pair's distance over time (noise, seed 1) relative to its mean,
    and the per-seed max CV against the 5 % threshold."""
    no = runs["noise"]
    tr = no["trace"]
    fig, axs = P.subplots(1, 2, figsize=(12, 4), width_ratios=(2.2, 1))
    for i, j in _pairs(no["info"]):
        d = np.linalg.norm(tr[f"agent{i}.state"][:, :3] - tr[f"agent{j}.state"][:, :3], axis=1)
        axs[0].plot(tr.t, d / d.mean() - 1, lw=0.7, label=f"{i}-{j}")
    axs[0].axhspan(-0.05, 0.05, color="g", alpha=0.1, label="+-5 %")
    axs[0].set_xlabel("t [s]"), axs[0].set_ylabel("distance / its mean - 1")
    axs[0].grid(alpha=0.3), axs[0].legend(fontsize=7, ncol=3)
    axs[0].set_title("Fig. 15: neighbour distances under noise (hybrid, seed 1)", fontsize=9)
    for k, key in enumerate(("nominal", "noise")):
        cv = runs[key]["seeds"]["cv"]
        axs[1].plot(np.full(len(cv), k) + np.linspace(-0.1, 0.1, len(cv)), cv, "o", ms=3)
        _errorbars(axs[1], [k + 0.25], [_ci(cv)], fmt="s", color="k")
    axs[1].axhline(0.05, color="r", ls="--", label="C8 threshold 0.05")
    axs[1].set_xticks([0, 1], ["paper-nominal", "paper-noise"]), axs[1].set_ylim(0, 0.06)
    axs[1].set_ylabel("max CV over neighbour pairs"), axs[1].grid(alpha=0.3)
    axs[1].legend(fontsize=7), axs[1].set_title(f"per seed ({len(SEEDS)}), mean and 95 % CI",
                                                fontsize=9)
    return _save(fig, folder / "fig15_distances.png")


def _envelope_figure(P, folder: Path, env: dict) -> Path:
    """Fig. 13: the fault envelope under noise (:mod:`studies.paper.fault`)."""
    from .fault import plot_fault_envelope

    return plot_fault_envelope(env, folder / "fig13_fault_envelope.png")


def _maneuver_figure(P, folder: Path, run: dict) -> Path:
    tr, s, sc = run["trace"], run["summary"], run["sc"]
    tb, db = np.array(s["bounds"]["torque_Nm"]), np.array(s["bounds"]["dtorque_Nm"])
    agent = 1
    cmd, app = tr[f"agent{agent}.torque_cmd"], tr[f"agent{agent}.torque"]
    fig, axs = P.subplots(5, 1, figsize=(9, 9), sharex=True, height_ratios=(2, 2, 2, 2, 0.7))
    for ax, k in ((axs[0], 0), (axs[1], 2)):
        ax.plot(tr.t, cmd[:, k], lw=0.7, label=f"tau{k + 1} commanded")
        ax.plot(tr.t, app[:, k], lw=0.7, ls=":", label=f"tau{k + 1} applied")
        ax.axhline(tb[k], color="r", ls="--", lw=1, label="hard bound")
        ax.axhline(-tb[k], color="r", ls="--", lw=1)
        ax.set_ylabel(f"tau{k + 1} [N m]"), ax.grid(alpha=0.3), ax.legend(fontsize=7, ncol=3)
    for ax, k in ((axs[2], 0), (axs[3], 2)):
        ax.plot(tr.t[1:], np.diff(cmd[:, k]), lw=0.7, label=f"d tau{k + 1} per step")
        ax.axhline(db[k], color="r", ls="--", lw=1, label="rate bound")
        ax.axhline(-db[k], color="r", ls="--", lw=1)
        ax.set_ylabel(f"d tau{k + 1} [N m]"), ax.grid(alpha=0.3), ax.legend(fontsize=7)
    _mode_strip(axs[4], tr, [agent], sc.disturbance.sine_start)
    axs[0].set_title(f"Fig. 14: paper-maneuver, hybrid, agent {agent}: commanded torque and "
                     f"its rate against the bounds (seed 1)", fontsize=9)
    return _save(fig, folder / "fig14_maneuver_bounds.png")




def _draw_front(ax, pts, key, label, bold=False) -> None:
    """All tunings of an architecture (markers) and its frontier (line) with the 95 %
    band of the error along it."""
    from .frontier import pareto

    if not pts:
        return
    from . import plan

    col, mk = plan.arch(key).style  # (the registry's, or a switching law's)
    ax.plot([p["x"] for p in pts], [p["y"] for p in pts], mk, color=col, ms=4, alpha=0.45,
            mec="none")
    fr = pareto(pts)
    xs = [p["x"] for p in fr]
    ax.plot(xs, [p["y"] for p in fr], "-", marker=mk, color=col, lw=2.2 if bold else 1.2,
            ms=5, label=label)
    lo = [p["y_ci"][0] if np.isfinite(p["y_ci"][0]) else p["y"] for p in fr]
    hi = [p["y_ci"][1] if np.isfinite(p["y_ci"][1]) else p["y"] for p in fr]
    if len(fr) > 1:
        ax.fill_between(xs, lo, hi, color=col, alpha=0.18, lw=0)
    else:
        ax.errorbar(xs, [fr[0]["y"]], yerr=[[fr[0]["y"] - lo[0]], [hi[0] - fr[0]["y"]]],
                    color=col, capsize=2, lw=1)


def frontier_figure(P, folder: Path, rows: list[dict], regime: str) -> Path:
    """One regime's frontiers: attitude error against RMS torque rate and against RMS
    torque, position error against torque rate, every fixed architecture and the hybrid
    with their bands; and the switching laws against the best fixed controller's
    frontier, the random time share and the time-sharing curve of MPC and tube."""
    from . import plan
    from .frontier import pareto, points, time_share

    scen, title = plan.REGIMES[regime]
    fig, axs = P.subplots(2, 2, figsize=(13, 10))
    panels = ((axs[0, 0], "dtau", "att", "RMS torque rate [N m/s]",
               "RMS attitude error after onset [rad]"),
              (axs[0, 1], "tau", "att", "RMS torque [N m]", "RMS attitude error after onset [rad]"),
              (axs[1, 0], "dtau", "pos", "RMS torque rate [N m/s]",
               "RMS position error after onset [m]"))
    for ax, x, y, xl, yl in panels:
        for k in [*plan.FIXED, "hybrid"]:
            _draw_front(ax, points(rows, scen, k, x, y), k, plan.arch(k).label, k == "hybrid")
        if (x, y) == ("dtau", "att"):  # the retuned MPCs, named
            for p in points(rows, scen, "mpc", x, y):
                ax.annotate(p["tuning"].split(",")[0].replace("q_angle=", "q "), (p["x"], p["y"]),
                            fontsize=6, xytext=(-4, -9), textcoords="offset points", color="C0",
                            ha="right")
        ax.set_xscale("log"), ax.set_yscale("log")
        ax.set_xlabel(xl), ax.set_ylabel(yl), ax.grid(alpha=0.3, which="both")
    axs[0, 0].legend(fontsize=7, loc="upper right")
    ax = axs[1, 1]
    fixed = pareto([p for k in plan.FIXED for p in points(rows, scen, k)])
    ax.plot([p["x"] for p in fixed], [p["y"] for p in fixed], "-", color="0.2", lw=2.5,
            alpha=0.5, label="best fixed controller (all fixed tunings)")
    for k in ("hybrid", "sw_constraint", "sw_disturbance", "sw_random"):
        _draw_front(ax, points(rows, scen, k), k, plan.arch(k).label, k == "hybrid")
    ends = [[p for p in points(rows, scen, k) if p["tuning"] == t]
            for k, t in (("mpc", "q_angle=1000, q_rate=10"), ("tube", "lqr_q_angle=2000"))]
    if all(ends):
        a, b = ends[0][0], ends[1][0]
        c = time_share((a["x"], a["y"]), (b["x"], b["y"]), np.linspace(0, 1, 41))
        ax.plot(c[:, 0], c[:, 1], "--", color="C6", lw=1.3,
                label="time sharing MPC / tube (scenario tunings)")
        ax.plot([a["x"], b["x"]], [a["y"], b["y"]], ":", color="C6", lw=1,
                label="straight chord (not a mixture)")
    null = [r for r in rows if r["run"] == f"null_{regime}"]
    if null:
        ax.plot(np.mean([r["dtau"] for r in null]), np.mean([r["att"] for r in null]), "*",
                color="r", ms=12, label=f"random at the hybrid's share ({null[0]['tuning']})")
    ax.set_xscale("log"), ax.set_yscale("log"), ax.grid(alpha=0.3, which="both")
    ax.set_xlabel("RMS torque rate [N m/s]"), ax.set_ylabel("RMS attitude error after onset [rad]")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title("switching laws against the best fixed controller", fontsize=9)
    n = max((p["n"] for p in fixed), default=0)
    fig.suptitle(f"Frontiers {title}: mean over {n} paired seeds, band = 95 % CI of the error",
                 fontsize=10)
    return _save(fig, folder / f"frontier_{regime}.png")


def convergence_figure(P, folder: Path, tunings: dict) -> Path:
    """Each search's convergence, one panel per regime: the training frontier's
    hypervolume (as a share of its last value) against evaluations, per architecture,
    and whether its certificate held (solid: converged; dashed: a challenger beat it)."""
    from . import plan

    regimes = [r for r in plan.REGIMES if r in tunings.get("regimes", {})]
    cols = min(len(regimes), 3) or 1
    rows_ = -(-len(regimes) // cols) if regimes else 1
    fig, axs = P.subplots(rows_, cols, figsize=(5.2 * cols, 3.9 * rows_), squeeze=False)
    for ax, r in zip(axs.flat, regimes, strict=False):
        for key, rec in tunings["regimes"][r].items():
            h = np.array(rec["hypervolume"], dtype=float)
            if not len(h) or h[-1, 1] <= 0:
                continue
            col, _ = plan.arch(key).style
            ax.plot(h[:, 0], h[:, 1] / h[-1, 1], "-" if rec["converged"] else "--",
                    color=col, lw=1.3, label=f"{plan.arch(key).label} ({rec['evaluations']}"
                    f"{'' if rec['converged'] else ', not converged'})")
        ax.set_ylim(0, 1.05), ax.grid(alpha=0.3)
        ax.set_xlabel("evaluations (each on every training seed)")
        ax.set_ylabel("hypervolume / final")
        ax.set_title(plan.REGIMES[r][1], fontsize=8)
        ax.legend(fontsize=6, loc="lower right")
    for ax in list(axs.flat)[len(regimes):]:
        ax.set_visible(False)
    seeds = tunings.get("meta", {}).get("train_seeds", [])
    fig.suptitle(f"Search convergence on {len(seeds)} training seeds (evaluations in the "
                 f"legend include the certificate's challengers)", fontsize=10)
    return _save(fig, folder / "search_convergence.png")
