"""The study's figures (Figs. 1-15) from its runs, one function per figure or group."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np
from hycosim.studies.figures import (
    _save,
    attitude_error_plot,
    bound_lines,
    plt,
    set_scales,
    torque_plot,
    xy_plot,
)

from .stats import _ci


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


def _seed(run: dict) -> str:
    """Which seed a detail run's trace is, for its figure's title."""
    return f"seed {run['summary'].get('seed', '?')}"


def _outside(ax, **kw):
    """The legend right of the axes, off the data (and off a second scale on the right,
    :func:`~studies.figures.bound_lines`)."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.11 if ax.child_axes else 1.01, 1.0),
              borderaxespad=0.0, **{"fontsize": 7, **kw})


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
    axs[0].legend(fontsize=8, loc="center"), axs[0].grid(alpha=0.3)
    axs[0].set_title("Fig. 1: nominal tracking (deterministic: one run)")
    for k, lab in enumerate("xyz"):
        axs[1].plot(tr.t, x[:, k] - r[:, k], label=f"{lab} - {lab}_ref")
    axs[1].set_xlabel("t [s]"), axs[1].set_ylabel("position error [m]"), axs[1].grid(alpha=0.3)
    _outside(axs[1], fontsize=8), axs[1].set_title("leader position error")
    f["fig1"] = _save(fig, folder / "fig01_nominal_tracking.png")
    fig, ax = P.subplots(figsize=(9.5, 3.5))
    e = np.abs(_att_err(tr, 0))
    for k, name in enumerate(("phi", "theta", "psi")):
        zero = "\n(exactly 0; drawn at 1e-12)" if not e[:, k].any() else ""
        ax.semilogy(tr.t, np.maximum(e[:, k], 1e-12), lw=0.8, label=f"|e_{name}|{zero}")
    ax.axhline(1e-3, color="k", ls="--", lw=0.8, label="C2 threshold 1e-3 rad")
    ax.set_xlabel("t [s]"), ax.set_ylabel("|attitude error| [rad]"), ax.grid(alpha=0.3)
    _outside(ax, fontsize=8)
    ax.set_title("Fig. 2: attitude error, agent 0, nominal (deterministic: one run; log scale)",
                 fontsize=10)
    f["fig2"] = _save(fig, folder / "fig02_attitude_error.png")
    fig, axs = P.subplots(3, 1, figsize=(8.5, 6), sharex=True)
    # the nominal run first, so that the bounds' scale (bound_lines) sees both runs
    torque_plot(axs, tr, 0, s, label="nominal", bounds=False, color="C1")
    torque_plot(axs, runs["noise"]["trace"], 0, runs["noise"]["summary"],
                label=f"noise / hybrid ({_seed(runs['noise'])})", color="C0")
    # above the axes (replacing torque_plot's inside them): right of them is the % scale
    axs[0].legend(loc="lower right", bbox_to_anchor=(1.0, 1.01), ncol=2, fontsize=7,
                  borderaxespad=0.0)
    axs[0].set_title("Fig. 3: applied torques of agent 0\nand the hard bounds", fontsize=10,
                     loc="left")
    f["fig3"] = _save(fig, folder / "fig03_control_bounds.png")
    f["fig4"] = _optimiser_figure(P, folder, runs["nmpc"])
    fig, ax = P.subplots(figsize=(6, 5))
    xy_plot(ax, tr, n, "Fig. 5: formation, nominal (deterministic: one run)")
    f["fig5"] = _save(fig, folder / "fig05_formation_nominal.png")
    no = runs["noise"]
    sc2, tr2, s2 = no["sc"], no["trace"], no["summary"]
    t_noise = sc2.disturbance.noise_start
    fig, axs = P.subplots(2, 1, figsize=(8, 5), sharex=True, height_ratios=(3, 1.3))
    attitude_error_plot(axs[0], tr2, 0, s2)
    axs[0].set_xlabel("")
    axs[0].axvline(t_noise, color="r", lw=1, label="noise starts")
    axs[0].legend(fontsize=7, ncol=4, loc="upper right")
    axs[0].set_title(f"Fig. 6: attitude error under noise, agent 0, hybrid ({_seed(no)})")
    _mode_strip(axs[1], tr2, range(n), t_noise)
    f["fig6"] = _save(fig, folder / "fig06_noise_attitude_error.png")
    fig, ax = P.subplots(figsize=(6, 5))
    xy_plot(ax, tr2, n, f"Fig. 7: formation under noise and disturbance (hybrid, {_seed(no)})")
    _snapshots(ax, tr2, no["info"], n)
    ax.title.set_fontsize(10)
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
    ax.grid(alpha=0.3), ax.legend(markerscale=6, fontsize=8, loc="upper left")
    ax.set_title(f"Fig. 8: phase portrait, agent 0 roll, hybrid ({_seed(no)}), after t = "
                 f"{t_noise:g} s", fontsize=9)
    f["fig8"] = _save(fig, folder / "fig08_phase_portrait.png")
    tr3 = runs["noise_mpc"]["trace"]
    c = sc2.controller["hybrid"]
    fig, axs = P.subplots(2, 1, figsize=(10.5, 5), sharex=True, height_ratios=(3, 0.8))
    ax = axs[0]
    ax.semilogy(tr3.t, np.abs(_att_err(tr3, 1)).max(axis=1), lw=0.6,
                label=runs["noise_mpc"]["label"])
    ax.semilogy(tr2.t, np.abs(_att_err(tr2, 1)).max(axis=1), lw=0.6, label="hybrid")
    ax.axhspan(c.eps - c.hysteresis, c.eps + c.hysteresis, color="k", alpha=0.15,
               label="eps +- hysteresis\n(MPC->TUBE above,\nTUBE->MPC below)")
    ax.axhline(c.eps, color="k", ls="--", lw=0.8, label="eps")
    for x_ in s2["switches"]:
        if x_["agent"] == 1:
            ax.plot(x_["t"], c.eps + (c.hysteresis if x_["to"] == "TUBE" else
                                         -c.hysteresis),
                    "^" if x_["to"] == "TUBE" else "v", ms=4,
                    color="C3" if x_["to"] == "TUBE" else "C0")
    ax.plot([], [], "^", color="C3", ms=4, label="switch to TUBE")
    ax.plot([], [], "v", color="C0", ms=4, label="switch to MPC")
    ax.set_ylim(1e-5, None), ax.set_ylabel("||e_Theta||_inf [rad] (guard input)")
    ax.grid(alpha=0.3)
    _outside(ax)
    ax.set_title(f"Fig. 9: the guard's input, MPC against hybrid under noise, agent 1 "
                 f"({_seed(no)})", fontsize=9)
    _mode_strip(axs[1], tr2, [1], t_noise)
    f["fig9"] = _save(fig, folder / "fig09_mpc_vs_hybrid.png")
    fig, ax = P.subplots(figsize=(9.5, 3.5))
    for key in ("noise", "noise_pid-attitude", "noise_pid"):
        trx = runs[key]["trace"]
        err = np.linalg.norm(trx["agent0.state"][:, :3] - trx["reference"][:, :3], axis=1)
        ax.plot(trx.t, err, lw=0.8, label=runs[key]["label"])
    ax.axvline(sc2.disturbance.constant_start, color="r", lw=1, label="disturbance starts")
    ax.set_xlabel("t [s]"), ax.set_ylabel("leader position error [m]"), ax.grid(alpha=0.3)
    _outside(ax, fontsize=8)
    ax.set_title(f"Fig. 11: hybrid against PID under noise and disturbance ({_seed(no)})",
                 fontsize=10)
    f["fig11"] = _save(fig, folder / "fig11_hybrid_vs_pid.png")
    f["fig13"] = _envelope_figure(P, folder, envelope)
    f["fig14"] = _maneuver_figure(P, folder, runs["maneuver"])
    f["fig15"] = _distance_figure(P, folder, runs)
    return {k: str(v.relative_to(folder.parent)) for k, v in f.items()}


def _optimiser_figure(P, folder: Path, nm: dict) -> Path:
    """Fig. 4: the first solve's cost per Gauss-Newton iteration (Armijo against the
    paper's fixed step) and the NMPC's closed loop with its iterations per step."""
    from .runs import convergence_factor

    fig = P.figure(figsize=(12, 4.6))
    gs = fig.add_gridspec(2, 2, height_ratios=(3, 1.1))
    ax = fig.add_subplot(gs[:, 0])
    f_star = min(min(nm["histories"][0]), min(nm["fixed_step_history"]))
    for h, lab in ((nm["histories"][0], "Armijo line search (c1 = 1e-4)"),
                   (nm["fixed_step_history"], "fixed step alpha = 0.2 (paper):\nmeasured "
                    f"factor {convergence_factor(nm['fixed_step_history']):.3f} per iteration "
                    "(linear)")):
        h = np.array(h)
        ax.semilogy(np.arange(len(h)), h - f_star + 1e-6, "o-", ms=3, label=lab)
    ax.set_xlabel("Gauss-Newton iteration"), ax.set_ylabel("f - f* (+1e-6)")
    ax.set_title("Fig. 4: first solve, cost per iteration (NMPC with gyroscopic terms; "
                 "deterministic)", fontsize=9)
    ax.legend(fontsize=7, loc="upper right"), ax.grid(alpha=0.3)
    tt = np.arange(len(nm["states"])) * nm["dt"]
    top = fig.add_subplot(gs[0, 1])
    for j, lab in enumerate(("e_phi", "e_theta", "e_psi")):
        top.plot(tt, np.degrees(nm["states"][:, j]), label=lab)
    top.set_ylabel("attitude error [deg]"), top.grid(alpha=0.3)
    top.tick_params(labelbottom=False)
    _outside(top)
    top.set_title("NMPC closed loop from 20 deg errors", fontsize=9)
    bot = fig.add_subplot(gs[1, 1], sharex=top)
    bot.step(tt[:-1], nm["iterations"], where="post", color="k", lw=0.8)
    bot.set_ylabel("GN iterations\nper step", fontsize=8), bot.set_xlabel("t [s]")
    hi = max(nm["iterations"], default=1)
    bot.set_yticks(range(0, hi + 1, max(1, -(-hi // 4)))), bot.set_ylim(0, hi + 0.5)
    bot.grid(alpha=0.3)
    return _save(fig, folder / "fig04_optimiser.png")


def _pairs(info) -> list[tuple[int, int]]:
    """The neighbour pairs of one copy of the formation (``info`` of a batch)."""
    return sorted({(min(i, j), max(i, j)) for i, j in info.base[0].edge_set()})


def _snapshots(ax, tr, info, n: int, count: int = 4) -> None:
    """Formation snapshots: agents (filled), their slots (reference + offset, hollow) and
    the graph edges between neighbours, at ``count`` instants; each labelled with its time
    outward from the reference's centre, instants where the formation is back at the same
    place (a closed lap) sharing one label."""
    off = info.base[1]
    centre = tr["reference"][:, :2].mean(axis=0)
    scale = float(np.ptp(tr["reference"][:, :2], axis=0).max()) or 1.0
    labels: list[tuple[np.ndarray, np.ndarray, list[float]]] = []
    for k in np.linspace(0, len(tr.t) - 1, count).astype(int):
        pos = np.array([tr[f"agent{i}.state"][k, :2] for i in range(n)])
        for i, j in _pairs(info):
            ax.plot(*pos[[i, j]].T, color="0.4", lw=0.7)
        ax.plot(*(tr["reference"][k, :2] + off[:, :2]).T, "o", mfc="none", mec="k", ms=7)
        ax.scatter(*pos.T, c=[f"C{i}" for i in range(n)], s=14, zorder=3)
        mid = pos.mean(axis=0)
        same = next((lab for lab in labels if np.linalg.norm(lab[0] - mid) < 0.05 * scale),
                    None)
        if same is None:
            labels.append((mid, pos, [float(tr.t[k])]))
        else:
            same[2].append(float(tr.t[k]))
    for mid, pos, times in labels:
        d = mid - centre
        d = d / (np.linalg.norm(d) or 1.0)
        out = pos[np.argmax((pos - mid) @ d)]  # the agent furthest out: the label beyond it
        ax.annotate("t = " + ", ".join(f"{t:.0f}" for t in times) + " s", out,
                    xytext=tuple(9.0 * d), textcoords="offset points", fontsize=7.5,
                    ha="left" if d[0] >= 0 else "right", va="bottom" if d[1] >= 0 else "top",
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                          "alpha": 0.8})


def _distance_figure(P, folder: Path, runs: dict) -> Path:
    """C8: each neighbour pair's distance over time (noise, its first seed) relative to its
    mean, and the per-seed max CV against the 5 % threshold (the seeds counted from the
    data)."""
    no = runs["noise"]
    tr = no["trace"]
    fig, axs = P.subplots(1, 2, figsize=(13, 4), width_ratios=(2.2, 1))
    for i, j in _pairs(no["info"]):
        d = np.linalg.norm(tr[f"agent{i}.state"][:, :3] - tr[f"agent{j}.state"][:, :3], axis=1)
        axs[0].plot(tr.t, d / d.mean() - 1, lw=0.7, label=f"{i}-{j}")
    axs[0].axhspan(-0.05, 0.05, color="g", alpha=0.1, label="+-5 %")
    axs[0].set_xlabel("t [s]"), axs[0].set_ylabel("distance / its mean - 1")
    axs[0].grid(alpha=0.3), _outside(axs[0])
    axs[0].set_title(f"Fig. 15: neighbour distances under noise (hybrid, {_seed(no)})",
                     fontsize=9)
    counts = []
    for k, key in enumerate(("nominal", "noise")):
        cv = runs[key]["seeds"]["cv"]
        counts.append(len(cv))
        axs[1].plot(np.full(len(cv), k) + np.linspace(-0.1, 0.1, len(cv)), cv, "o", ms=3)
        if len(cv) > 1:
            _errorbars(axs[1], [k + 0.25], [_ci(cv)], fmt="s", color="k")
    axs[1].axhline(0.05, color="r", ls="--", label="C8 threshold 0.05")
    axs[1].set_xticks([0, 1], [f"paper-nominal\n({counts[0]} run"
                               f"{'' if counts[0] == 1 else 's'})",
                               f"paper-noise\n({counts[1]} seeds)"])
    axs[1].set_ylim(0, 0.06)
    axs[1].set_ylabel("max CV over neighbour pairs"), axs[1].grid(alpha=0.3)
    axs[1].legend(fontsize=7, loc="upper left")
    axs[1].set_title(f"per seed (paper-noise: {counts[1]} seeds, mean and 95 % CI)",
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
    fig, axs = P.subplots(5, 1, figsize=(10.5, 9), sharex=True, height_ratios=(2, 2, 2, 2, 0.7))
    for ax, k in ((axs[0], 0), (axs[1], 2)):
        ax.plot(tr.t, cmd[:, k], lw=0.7, label=f"tau{k + 1} commanded")
        ax.plot(tr.t, app[:, k], lw=0.7, ls=":", label=f"tau{k + 1} applied")
        bound_lines(ax, float(tb[k]), "hard bound", "N m")
        ax.set_ylabel(f"tau{k + 1} [N m]"), ax.grid(alpha=0.3), _outside(ax)
    for ax, k in ((axs[2], 0), (axs[3], 2)):
        ax.plot(tr.t[1:], np.diff(cmd[:, k]), lw=0.7, label=f"d tau{k + 1} per step")
        bound_lines(ax, float(db[k]), "rate bound", "N m")
        ax.set_ylabel(f"d tau{k + 1} [N m]"), ax.grid(alpha=0.3), _outside(ax)
    _mode_strip(axs[4], tr, [agent], sc.disturbance.sine_start)
    axs[0].set_title(f"Fig. 14: paper-maneuver, hybrid, agent {agent}: commanded torque and "
                     f"its rate against the bounds ({_seed(run)})", fontsize=9)
    return _save(fig, folder / "fig14_maneuver_bounds.png")




def seeds_label(seeds) -> str:
    """Seeds as a title states them: ``seeds 1-12``, ``seeds 1, 3, 7``, ``seed 1``."""
    s = sorted({int(x) for x in seeds})
    if not s:
        return "no seeds"
    if len(s) > 2 and s == list(range(s[0], s[-1] + 1)):
        return f"seeds {s[0]}-{s[-1]}"
    return ("seed " if len(s) == 1 else "seeds ") + ", ".join(map(str, s))


def _finite(v: float, fallback: float) -> float:
    return v if np.isfinite(v) else fallback


def _extent(pts, axis: str) -> list[float]:
    """The values an axis shows for ``pts``: means and interval ends."""
    out = []
    for p in pts:
        lo, hi = p[f"{axis}_ci"]
        out += [p[axis], _finite(lo, p[axis]), _finite(hi, p[axis])]
    return out


def _draw_front(ax, pts, key, label, bold=False, bars: str = "y") -> None:
    """All tunings of an architecture (faint markers) and its frontier (line), each
    frontier point with its 95 % interval of the error (``bars="y"``) or of both
    coordinates (``"xy"``) as bars, and the error's as a band along the line."""
    from .frontier import pareto

    if not pts:
        return
    from . import plan

    col, mk = plan.arch(key).style  # (the registry's, or a switching law's)
    ax.plot([p["x"] for p in pts], [p["y"] for p in pts], mk, color=col, ms=4, alpha=0.35,
            mec="none")
    fr = pareto(pts)
    xs = [p["x"] for p in fr]
    ys = [p["y"] for p in fr]
    ax.plot(xs, ys, "-", marker=mk, color=col, lw=2.2 if bold else 1.2, ms=5, label=label)
    lo = [_finite(p["y_ci"][0], p["y"]) for p in fr]
    hi = [_finite(p["y_ci"][1], p["y"]) for p in fr]
    if len(fr) > 1:
        ax.fill_between(xs, lo, hi, color=col, alpha=0.25, lw=0.6, edgecolor=col)
    xe = None
    if "x" in bars:
        xe = [[p["x"] - _finite(p["x_ci"][0], p["x"]) for p in fr],
              [_finite(p["x_ci"][1], p["x"]) - p["x"] for p in fr]]
    if "y" in bars:
        ye = [[p["y"] - a for p, a in zip(fr, lo, strict=True)],
              [b - p["y"] for p, b in zip(fr, hi, strict=True)]]
        ax.errorbar(xs, ys, xerr=xe, yerr=ye, fmt="none", ecolor=col, capsize=2.5, lw=0.9)


def _scaled(ax, pts, bars: str = "y") -> None:
    """Each axis linear or log by the range the points span (with their intervals where
    they are drawn, ``bars``)."""
    if pts:
        set_scales(ax, x=_extent(pts, "x") if "x" in bars else [p["x"] for p in pts],
                   y=_extent(pts, "y") if "y" in bars else [p["y"] for p in pts])


def _zoom(ax, xs: list[float], ys: list[float], pad: float = 0.08) -> None:
    """Limit ``ax`` to the values ``xs``, ``ys`` with a margin of ``pad`` of their span
    (of its logarithm on a log axis, which a linear margin would push below zero)."""
    for vals, scale, setlim in ((xs, ax.get_xscale(), ax.set_xlim),
                                (ys, ax.get_yscale(), ax.set_ylim)):
        v = np.asarray(vals, dtype=float)
        v = v[np.isfinite(v) & ((v > 0) if scale == "log" else True)]
        if not len(v):
            continue
        lo, hi = float(v.min()), float(v.max())
        if scale == "log":
            f = (hi / lo) ** pad if hi > lo else 1.2
            setlim(lo / f, hi * f)
        else:
            d = pad * (hi - lo or abs(hi) or 1.0)
            setlim(lo - d, hi + d)


def _short(tuning: str) -> str:
    """A tuning's first setting, short enough to label a point."""
    return tuning.split(",")[0].replace("q_angle=", "q ").replace("lqr_q_angle=", "lqr q ")


def _paired_panel(ax, rows: list[dict], scen: str, seeds: str) -> list:
    """The dominance tests against the hybrid, drawn: for the MPC and the tube, the paired
    difference hybrid - other (mrad, 95 % CI over the seeds) of every pair the test
    compares. Filled: each hybrid frontier point against the best of the other's
    frontier points of no more effort (all above 0: the other dominates the hybrid);
    hollow: the best hybrid point of no more effort against each of the other's points
    (all below 0: the hybrid dominates it)."""
    from . import plan
    from .frontier import dominance, pareto, points

    hyb = pareto(points(rows, scen, "hybrid"))
    xs = []
    for k in ("mpc", "tube"):
        ref = pareto(points(rows, scen, k))
        col, mk = plan.arch(k).style
        lab = plan.arch(k).label
        for comp, sign, face, text in (
                (dominance(ref, hyb)["compared"], -1.0, col,
                 f"hybrid point - best {lab} point of no more effort"),
                (dominance(hyb, ref)["compared"], 1.0, "white",
                 f"best hybrid point of no more effort - {lab} point")):
            if not comp:
                continue
            x = np.array([c["b_x"] for c in comp])
            m = np.array([sign * c["diff"]["mean"] for c in comp]) * 1e3
            ends = np.array([[sign * _finite(c["diff"][e], c["diff"]["mean"]) for e in
                              ("low", "high")] for c in comp]) * 1e3
            lo, hi = ends.min(axis=1), ends.max(axis=1)
            ax.errorbar(x, m, yerr=[m - lo, hi - m], fmt=mk, color=col, mfc=face, ms=6,
                        capsize=4, lw=1.2, label=text)
            xs += list(x)
    ax.axhline(0.0, color="k", lw=0.9)
    set_scales(ax, x=xs)
    ax.grid(alpha=0.3, which="both")
    ax.set_xlabel("RMS torque rate of the compared point [N m/s]")
    ax.set_ylabel("paired difference hybrid - other [mrad]")
    ax.set_title(f"the dominance tests' comparisons, paired over {seeds}: 95 % CI "
                 "(unadjusted;\nthe verdicts correct over the report's family); above 0: the "
                 "other is better at no more effort", fontsize=8.5)
    return xs


def _switching_panel(ax, rows: list[dict], scen: str, regime: str) -> None:
    """The switching laws against the best fixed controller, zoomed onto the switching
    laws' effort range."""
    from . import plan
    from .frontier import pareto, points, time_share

    fixed = pareto([p for k in plan.FIXED for p in points(rows, scen, k)])
    ax.plot([p["x"] for p in fixed], [p["y"] for p in fixed], "-", color="0.2", lw=2.5,
            alpha=0.5, label="best fixed controller (all fixed tunings)")
    sw = []
    for k in ("hybrid", "sw_constraint", "sw_disturbance", "sw_random"):
        pts = points(rows, scen, k)
        _draw_front(ax, pts, k, plan.arch(k).label, k == "hybrid")
        sw += pareto(pts)  # the zoom: onto the laws' frontiers
    ends = [[p for p in points(rows, scen, k) if p["tuning"] == t]
            for k, t in (("mpc", "q_angle=1000, q_rate=10"), ("tube", "lqr_q_angle=2000"))]
    extra_x, extra_y = [], []
    if all(ends):
        a, b = ends[0][0], ends[1][0]
        c = time_share((a["x"], a["y"]), (b["x"], b["y"]), np.linspace(0, 1, 41))
        ax.plot(c[:, 0], c[:, 1], "--", color="C6", lw=1.3,
                label="time sharing MPC / tube (scenario tunings)")
        ax.plot([a["x"], b["x"]], [a["y"], b["y"]], ":", color="C6", lw=1,
                label="straight chord (not a mixture)")
        extra_x, extra_y = list(c[:, 0]), list(c[:, 1])
    null = [r for r in rows if r["run"] == f"null_{regime}"]
    if null:
        nx, ny = np.mean([r["dtau"] for r in null]), np.mean([r["att"] for r in null])
        ax.plot(nx, ny, "*", color="r", ms=12,
                label=f"random at the hybrid's share ({null[0]['tuning']})")
        extra_x, extra_y = [*extra_x, nx], [*extra_y, ny]
    xv = [p["x"] for p in sw] + extra_x
    if xv:
        x0, x1 = min(xv), max(xv)
        fx = np.array([p["x"] for p in fixed])
        fy = np.array([p["y"] for p in fixed])
        inside = list(fy[(fx >= x0) & (fx <= x1)])
        if len(fx):  # the fixed envelope where it crosses the panel's edges
            inside += list(np.interp([x0, x1], fx, fy))
        yv = _extent(sw, "y") + extra_y + inside
        set_scales(ax, x=xv, y=yv)
        _zoom(ax, [x0, x1], yv, pad=0.06)
    ax.grid(alpha=0.3, which="both")
    ax.set_xlabel("RMS torque rate [N m/s]")
    ax.set_ylabel("RMS attitude error after onset [rad]")
    ax.set_title("switching laws against the best fixed controller\n(zoomed onto the "
                 "switching laws' effort range)", fontsize=9)


def _nmpc_beside_mpc(ax, rows: list[dict], scen: str) -> list[dict]:
    """The Gauss-Newton NMPC where the study runs it (at the MPC's frontier tunings, on
    its own seeds: :data:`plan.NMPC`), each point joined to the MPC's run of the same
    tuning on the same seeds (hollow): the pair the nonlinear model is judged by, as the
    MPC's line is a mean over more seeds. Returns the points drawn."""
    import json

    from . import plan
    from .frontier import points

    nm = points(rows, scen, "nmpc")
    if not nm:
        return []
    col, mk = plan.arch("nmpc").style
    mcol, mmk = plan.arch("mpc").style
    pairs = []
    for p in nm:
        o = json.loads(next(iter(p["by_seed"].values()))["overrides"])
        mo = json.dumps({k.replace("controller.nmpc.", "controller.mpc."): v
                         for k, v in o.items() if k != "controller.nmpc.max_iter"},
                        sort_keys=True)
        mine = [r for r in rows if r["scenario"] == scen and r["arch"] == "mpc"
                and r["overrides"] == mo and r["seed"] in p["by_seed"]
                and r["status"] != "failed"]
        if len(mine) == len(p["by_seed"]):
            q = {"x": float(np.mean([r["dtau"] for r in mine])),
                 "y": float(np.mean([r["att"] for r in mine]))}
            ax.plot([p["x"], q["x"]], [p["y"], q["y"]], "-", color=col, lw=0.8)
            pairs.append(q)
    if pairs:
        seeds = sorted({s for p in nm for s in p["by_seed"]})
        ax.plot([q["x"] for q in pairs], [q["y"] for q in pairs], mmk, color=mcol, mfc="none",
                ms=10, ls="none", label=f"MPC at the same tunings on the NMPC's "
                                        f"seed{'s' if len(seeds) > 1 else ''} "
                                        f"{', '.join(map(str, seeds))}")
    # (on top, smaller: where the two coincide the NMPC sits inside the MPC's marker)
    ax.plot([p["x"] for p in nm], [p["y"] for p in nm], mk, color=col, ms=4.5, ls="none",
            label=plan.arch("nmpc").label)
    return nm + [{"x": q["x"], "y": q["y"], "x_ci": (q["x"], q["x"]),
                  "y_ci": (q["y"], q["y"])} for q in pairs]


def frontier_figure(P, folder: Path, rows: list[dict], regime: str) -> Path:
    """One regime's frontiers: attitude error against RMS torque rate and against RMS
    torque, position error against torque rate, every fixed architecture and the hybrid
    with their intervals; a zoom onto the MPC, the tube and the hybrid; the dominance
    tests of the hybrid against them as paired differences; and the switching laws
    against the best fixed controller's frontier, the random time share and the
    time-sharing curve of MPC and tube. Every axis is linear unless its range spans
    :data:`~studies.figures.LOG_RATIO`; legends sit in a column of their own."""
    from . import plan
    from .claims import _tried
    from .frontier import pareto, points
    from .search import both_margin

    scen, title = plan.REGIMES[regime]
    fig = P.figure(figsize=(21, 10.5))
    gs = fig.add_gridspec(2, 4, width_ratios=(1, 1, 1, 0.55))
    axs = [[fig.add_subplot(gs[r, c]) for c in range(3)] for r in range(2)]
    panels = ((axs[0][0], "dtau", "att", "RMS torque rate [N m/s]",
               "RMS attitude error after onset [rad]"),
              (axs[1][0], "tau", "att", "RMS torque [N m]",
               "RMS attitude error after onset [rad]"),
              (axs[1][1], "dtau", "pos", "RMS torque rate [N m/s]",
               "RMS position error after onset [m]"))
    used: set[int] = set()
    ns: list[int] = []
    for ax, x, y, xl, yl in panels:
        drawn, fronts = [], []
        for k in [*plan.FIXED, "hybrid"]:
            pts = points(rows, scen, k, x, y)
            _draw_front(ax, pts, k, plan.arch(k).label, k == "hybrid")
            drawn += pts
            fronts += pareto(pts)
        for p in drawn:
            used |= set(p["by_seed"])
            ns.append(p["n"])
        # onto the frontiers: a tuning far off them (one that barely controls) would
        # squash them into a corner
        _scaled(ax, fronts)
        _zoom(ax, [p["x"] for p in fronts], _extent(fronts, "y"))
        ax.set_xlabel(xl), ax.set_ylabel(yl), ax.grid(alpha=0.3, which="both")
    axs[0][0].set_title("every fixed architecture and the hybrid", fontsize=9)
    seeds = seeds_label(used)
    ax = axs[0][1]  # the zoom: the paper's three controllers' frontiers
    near = []
    for k in ("mpc", "tube", "hybrid"):
        pts = points(rows, scen, k)
        _draw_front(ax, pts, k, plan.arch(k).label, k == "hybrid", bars="xy")
        near += pareto(pts)
    near += _nmpc_beside_mpc(ax, rows, scen)
    # the hand-tuned MPCs that come within 5 % of its frontier in both error and effort
    # (what the study's hand check judges), labelled; one label a place
    front = [_tried(p) for p in pareto(points(rows, scen, "mpc"))]
    named: dict[tuple[float, float], list[str]] = {}
    for p in points(rows, scen, "mpc", roles=("hand",)):
        if front and both_margin(_tried(p), front) > math.log(0.95):
            named.setdefault((round(p["x"], 9), round(p["y"], 12)),
                             []).append(_short(p["tuning"]))
    # one label per place on the log-log panel: the names of a point within about a
    # tenth of a decade of a labelled one join its label (they printed over each other)
    labels: list[tuple[float, float, list[str]]] = []
    for (px, py), names in sorted(named.items()):
        lx, ly = math.log10(px), math.log10(py)
        near_one = next((lab for lab in labels if abs(lx - math.log10(lab[0])) < 0.12
                         and abs(ly - math.log10(lab[1])) < 0.08), None)
        if near_one is None:
            labels.append((px, py, list(names)))
        else:
            near_one[2].extend(names)
    for px, py, names in labels:
        ax.annotate(", ".join(dict.fromkeys(names)), (px, py), fontsize=6.5,
                    xytext=(-5, -10), textcoords="offset points",
                    color=plan.arch("mpc").style[0], ha="right")
    _scaled(ax, near, bars="xy")
    _zoom(ax, _extent(near, "x"), _extent(near, "y"))
    ax.set_xlabel("RMS torque rate [N m/s]"), ax.set_ylabel("RMS attitude error after onset [rad]")
    ax.grid(alpha=0.3, which="both")
    ax.set_title("zoom: MPC, tube-MPC and hybrid (bars: 95 % CI in both coordinates)"
                 + ("; the NMPC" if points(rows, scen, "nmpc") else ""), fontsize=9)
    _paired_panel(axs[0][2], rows, scen, seeds)
    _switching_panel(axs[1][2], rows, scen, regime)
    for r, (src, extra) in enumerate(((axs[0][0], axs[0][2]), (axs[1][2], None))):
        lax = fig.add_subplot(gs[r, 3])
        lax.axis("off")
        h, lab = src.get_legend_handles_labels()
        if extra is not None:
            for more in (axs[0][1], extra):  # (the zoom's own: the NMPC and its pair)
                h2, l2 = more.get_legend_handles_labels()
                keep = [i for i, t in enumerate(l2) if t not in lab]
                h, lab = [*h, *(h2[i] for i in keep)], [*lab, *(l2[i] for i in keep)]
        if h:
            lax.legend(h, lab, loc="center left", bbox_to_anchor=(-0.12, 0.5), fontsize=7.5,
                       frameon=False,
                       title=("architectures; dominance tests" if r == 0 else
                              "switching laws"), title_fontsize=8)
    span = f"{min(ns)}" if ns and min(ns) == max(ns) else \
        f"{min(ns, default=0)}-{max(ns, default=0)}"
    fig.suptitle(f"Frontiers {title}\nmeans over {seeds} ({span} paired seeds per tuning); "
                 f"bars and bands = 95 % CI of the mean", fontsize=10)
    return _save(fig, folder / f"frontier_{regime}.png")


def convergence_figure(P, folder: Path, tunings: dict) -> Path:
    """Each search's convergence, one panel per regime: the training frontier's
    hypervolume (as a share of its last value) against evaluations, per architecture,
    and whether it converged (solid; dashed: its certificate or its last attack round beat
    it)."""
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
        # wrapped to the panel's width: a long title ran into its neighbour's
        ax.set_title(textwrap.fill(plan.REGIMES[r][1], 62), fontsize=8)
        ax.legend(fontsize=6, loc="lower right")
    for ax in list(axs.flat)[len(regimes):]:
        ax.set_visible(False)
    seeds = tunings.get("meta", {}).get("train_seeds", [])
    fig.suptitle(f"Search convergence on {len(seeds)} training seeds (evaluations in the "
                 f"legend include the certificate's challengers)", fontsize=10)
    return _save(fig, folder / "search_convergence.png")
