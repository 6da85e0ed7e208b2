"""The paper's claims C1-C8 as a data table, evaluated from the per-run table alone.

:data:`CLAIMS` holds per claim its statement, what is measured, the threshold and its
reason, the scope and the figures; :func:`evaluate` turns the rows of ``runs.csv``
(or ``runs.parquet``) into ``claims.json``'s entries, and :func:`frontier_tables` and
:func:`switching_table` give the dominance verdicts and the switching-law table the
verdicts of C5 and C7 follow from. Nothing here runs a simulation or draws a figure.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Mapping
from contextvars import ContextVar
from dataclasses import dataclass, field

import numpy as np
from hycosim.studies.controllers import architecture, registered

from . import plan
from .frontier import beats_envelope, dominance, paired, pareto, points, verdict
from .runs import NMPC_ARMIJO, NMPC_FIXED_STEP
from .search import Tried, beats, beats_both, both_margin
from .stats import Family, _ci

__all__ = ["CLAIMS", "Claim", "compute_table", "convergence_table", "evaluate", "failed_runs",
           "frontier_tables", "judge", "switching_table", "verdict_line"]


def _sel(rows, **match) -> list[dict]:
    return [r for r in rows if all(r[k] == v for k, v in match.items())]


def _stat(values) -> dict:
    """Mean and 95 % CI; one value (a deterministic run) has no interval (NaN)."""
    v = [float(x) for x in values]
    if not v:
        return {"mean": math.nan, "low": math.nan, "high": math.nan, "n": 0}
    return _ci(v)


def _nanmean(v) -> float:
    v = [x for x in v if math.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


def _fmt(st: dict, d: str = ".3g") -> str:
    if st["n"] <= 1 or not math.isfinite(st["low"]):
        return f"{st['mean']:{d}} (n = {st['n']}, deterministic: no interval)"
    return f"{st['mean']:{d}} (95 % CI {st['low']:{d}} .. {st['high']:{d}}, n = {st['n']})"


#: The family of every paired comparison of one evaluation (:func:`judge`), or None.
_FAMILY: ContextVar[Family | None] = ContextVar("family", default=None)


def _front(rows, scenario, arch, x="dtau", y="att"):
    """``arch``'s frontier in ``scenario``: its stored search frontier as found on the
    training seeds, measured here on the study's (held-out) seeds and not filtered again
    (choosing points by their means on the seeds they are tested on would bias the test);
    without a stored search, the Pareto points of its hand grid."""
    reg = plan.regime_of(scenario)
    if reg is not None and plan.stored_search(reg, arch):
        return points(rows, scenario, arch, x, y, roles=("frontier",))
    return pareto(points(rows, scenario, arch, x, y, roles=("grid", "scenario")))


# ------------------------------------------------------------------------ the claims

@dataclass(frozen=True)
class Claim:
    """One of the paper's claims: what it states, how it is decided and against what.

    ``decide(rows, claim)`` returns ``(statistic, holds, measured text)`` from the per-run
    table's rows and reads its thresholds from ``claim``: ``threshold`` (the quantity's
    limit; for C5 and C7 the dominance margin of the paired differences) and ``limits``
    (named secondary limits, e.g. C4's ``convergence_factor``).
    """

    id: str
    statement: str
    decide: Callable[[list[dict], Claim], tuple[dict, bool, str]]
    quantity: str
    scope: str
    threshold: float
    reason: str
    figures: tuple[str, ...]
    limits: Mapping[str, float] = field(default_factory=dict)


def _c1(rows, claim: Claim):
    st = _stat(r["pos_all"] for r in _sel(rows, run="nominal"))
    return st, st["mean"] < claim.threshold, f"mean RMS slot error {_fmt(st, '.4f')} m"


def _c2(rows, claim: Claim):
    st = _stat(r["late_att_max"] for r in _sel(rows, run="nominal"))
    return st, st["mean"] < claim.threshold, \
        f"max abs(e_Theta) over the last 10 s {_fmt(st)} rad"


_C3_RUNS = ("bounds", "bounds_tube", "maneuver", "maneuver_tube", "noise", "noise_tube",
            "fault")


def _c3(rows, claim: Claim):
    det = [r for r in rows if r["run"] in _C3_RUNS + ("bounds_mpc", "maneuver_mpc",
                                                       "noise_mpc")]
    viol = int(sum(r["violations"] for r in det))
    by_run: dict[str, list[dict]] = {}
    for r in det:
        by_run.setdefault(r["run"], []).append(r)
    per_seed: dict[int, float] = {}
    for r in (r for r in det if r["run"] in _C3_RUNS):
        per_seed[r["seed"]] = per_seed.get(r["seed"], 0) + r["projections_inside_w"]
    st = _stat(per_seed.values())
    parts = [f"{k}: {int(sum(x['projected'] for x in v))} projections "
             f"({int(sum(x['projections_inside_w'] for x in v))} with the realised w inside W"
             f" over the second before; w outside W in "
             f"{100 * _nanmean([x['w_outside_share'] for x in v]):.1f} % of agent-steps), "
             f"{int(sum(x['fallbacks'] for x in v))} fallbacks (each clips its shifted plan), "
             f"QP share {100 * np.mean([x['qp_share'] for x in v]):.1f} %, command on a bound in "
             f"{100 * np.mean([x['active_share'] for x in v]):.2f} % of agent-steps"
             for k, v in by_run.items()]
    text = (f"applied (post-clip) bound violations: {viol} in all runs (every controller "
            f"clips or projects before the plant, so this cannot fail); the test that can "
            f"fail is the tube's guarantee: projections with the disturbance inside W per "
            f"seed {_fmt(st)}. Pre-clip activity per run, summed over seeds: "
            + "; ".join(parts))
    return st, viol == 0 and st["mean"] <= claim.threshold, text


def _c4(rows, claim: Claim):
    det = [r for r in rows if r["source"] == "detail" and r["arch"] != "nmpc"
           and not math.isnan(r["fb_solver"])]
    solver = [r for r in det if r["fb_solver"] > 0]
    per_seed: dict[int, float] = {}
    for r in det:
        per_seed[r["seed"]] = per_seed.get(r["seed"], 0) + r["fb_solver"]
    st = _stat(per_seed.values())
    causes = []
    by_run: dict[str, list] = {}
    for r in det:
        by_run.setdefault(r["run"], []).append(r)
    for k, v in by_run.items():
        n = [int(sum(x[c] for x in v)) for c in ("fb_solver", "fb_infeasible", "fb_after_loss")]
        if sum(n):
            t0 = np.nanmin([x["first_fallback_t"] for x in v])
            t1 = np.nanmax([x["last_fallback_t"] for x in v])
            lost = np.nanmin([x["lost_at"] for x in v]) if any(
                math.isfinite(x["lost_at"]) for x in v) else math.nan
            causes.append(f"{k} ({v[0]['n_seeds']} seed{'s' if len(v) > 1 else ''}): "
                          f"{n[0]} solver failures, {n[1]} infeasible tightened problems, "
                          f"{n[2]} after loss of control, at t = {t0:.4g}..{t1:.4g} s"
                          + (f" (control lost at {lost:.4g} s)" if math.isfinite(lost) else ""))
    fixed = _sel(rows, run="nmpc", tuning=NMPC_FIXED_STEP)
    arm = _sel(rows, run="nmpc", tuning=NMPC_ARMIJO)
    factor = fixed[0]["conv_factor"] if fixed else math.nan
    ok_arm = bool(arm) and arm[0]["armijo_share"] == 1.0
    text = (f"solver failures on a feasible problem per seed {_fmt(st)} "
            f"({len(solver)} runs with any); by cause: "
            + ("; ".join(causes) or "no fallback in any detail run")
            + f". Fig. 4: the paper's fixed step alpha = 0.2 converges linearly, measured "
              f"factor {factor:.3f} per iteration (cost decrease ratio; quadratic would drive "
              f"it to 0), not quadratically as the paper says; the Armijo search meets its "
              f"condition in {100 * arm[0]['armijo_share']:.0f} % of the closed-loop steps "
              f"with {arm[0]['iterations']:.2f} iterations per step" if arm else "")
    return st, st["mean"] <= claim.threshold and ok_arm \
        and factor < claim.limits["convergence_factor"], text


def _c5(rows, claim: Claim):
    out, holds_a, first = [], False, None
    for reg, (scen, _) in plan.REGIMES.items():
        v = verdict("the hybrid", _front(rows, scen, "hybrid"), "MPC", _front(rows, scen, "mpc"),
                    margin=claim.threshold, family=_FAMILY.get())
        worst = max(v["a_over_b"]["compared"], key=lambda c: c["diff"]["mean"], default=None)
        if reg == "a":
            holds_a = v["a_over_b"]["dominates"]
            first = worst["diff"] if worst else _stat([])
        extra = (f"; least favourable compared MPC point {worst['b']}: hybrid {worst['a']} - "
                 f"MPC = {_fmt(worst['diff'], '.3g')} rad" if worst else "")
        out.append(f"({reg}) {scen}: {v['text']}{extra}")
    text = ("frontiers of RMS attitude error after the onset against RMS torque rate, over "
            "each architecture's tunings, paired seeds: " + "; ".join(out))
    return first, holds_a, text


def _c6(rows, claim: Claim):
    st = _stat(r["formation"] for r in _sel(rows, run="noise"))
    return st, (st["high"] if st["n"] > 1 else st["mean"]) < claim.threshold, \
        f"formation RMS error {_fmt(st)} m (hybrid, paper-noise)"


def _c7(rows, claim: Claim):
    scen = plan.REGIMES["a"][0]
    hyb = _front(rows, scen, "hybrid", y="pos")
    parts, ok = [], True
    # attitude controllers under one outer loop: the classical ones on the hybrid's own
    # (the consensus law); a cascade with its own position loop compares outer loops, not
    # attitude controllers, and is left to the cascades among themselves
    outer = architecture("hybrid").outer
    same = [a.kind for a in registered() if a.classical and a.outer == outer]
    apart = [a.label for a in registered() if a.classical and a.outer != outer]
    for k in same:
        v = verdict("the hybrid", hyb, plan.arch(k).label, _front(rows, scen, k, y="pos"),
                    y="pos", margin=claim.threshold, family=_FAMILY.get())
        ok &= v["a_over_b"]["dominates"]
        parts.append(v["text"])
    if apart:
        parts.append(f"not compared: {', '.join(apart)} (its own position loop: a "
                     f"comparison of outer loops, not of attitude controllers)")
    a = _sel(rows, run="noise")
    b = _sel(rows, run="noise_pid-attitude")
    d = paired({"by_seed": {r["seed"]: r for r in b}}, {"by_seed": {r["seed"]: r for r in a}},
               "pos")
    text = ("position-error frontiers (RMS after the onset against RMS torque rate, "
            "paper-noise, paired seeds): " + "; ".join(parts)
            + f". At the scenario's tunings, attitude PID (tube-matched, rate D) - hybrid = "
              f"{_fmt(d, '.4f')} m")
    return d, ok, text


def _c8(rows, claim: Claim):
    cv = [r["cv"] for r in _sel(rows, run="noise")] + [r["cv"] for r in
                                                        _sel(rows, run="nominal")]
    st = _stat(cv)
    return st, max(cv, default=math.inf) < claim.threshold, \
        f"max coefficient of variation of the neighbour distances {_fmt(st, '.4f')} " \
        f"(largest {max(cv, default=math.nan):.4f})"


#: The claims C1-C8 (:class:`Claim`); each decider reads its claim's thresholds.
CLAIMS: tuple[Claim, ...] = (
    Claim(id="C1",
          statement="nominal tracking: each agent tracks its slot on the circle",
          decide=_c1,
          quantity="RMS slot error, mean over agents [m]",
          scope="paper-nominal (no noise: one run, n = 1)",
          threshold=0.1,
          reason="the paper shows the slots tracked without visible error at the 1.4-2 m spacing; "
                 "0.1 m is 5-7 % of it",
          figures=("fig01_nominal_tracking.png", "fig05_formation_nominal.png")),
    Claim(id="C2",
          statement="the attitude error converges (nominal)",
          decide=_c2,
          quantity="max abs(e_Theta) over the last 10 s [rad]",
          scope="paper-nominal (n = 1)",
          threshold=0.001,
          reason="the paper: the attitude error converges to zero (Fig. 2); 1e-3 rad is below "
                 "what its figure resolves",
          figures=("fig02_attitude_error.png",)),
    Claim(id="C3",
          statement="inputs never leave the hard bounds on tau and d tau, also where the bounds "
                    "bind",
          decide=_c3,
          quantity="tube projections with the realised disturbance inside W, per seed",
          scope="paper-bounds, paper-maneuver, paper-noise (hybrid, MPC, tube), paper-fault; "
                "scenario tunings",
          threshold=0,
          reason="the MPC's constraints and the tube's invariance guarantee the bounds; applied "
                 "violations cannot occur (every controller clips), so the test is the guarantee: "
                 "a projection while w stayed inside W is its failure",
          figures=("fig03_control_bounds.png", "fig14_maneuver_bounds.png")),
    Claim(id="C4",
          statement="the optimiser converges at every step, quadratically (Gauss-Newton, the "
                    "paper)",
          decide=_c4,
          quantity="QP solver failures on feasible problems per seed, before any loss of control",
          scope="the detail runs (scenario tunings); Fig. 4 on the attitude error model (n = 1)",
          threshold=0,
          reason="a fallback on a feasible problem is the optimiser's failure; an infeasible "
                 "tightened problem is the tube's design limit and a fallback after loss of "
                 "control is no test; 'quadratic' needs a convergence factor near 0 (< 0.1)",
          figures=("fig04_optimiser.png",),
          limits={"convergence_factor": 0.1}),
    Claim(id="C5",
          statement="under noise the hybrid lowers the attitude error below the primary MPC's",
          decide=_c5,
          quantity="paired difference hybrid - MPC of the RMS attitude error at the compared MPC "
                   "frontier point least favourable to the hybrid (paper-noise) [rad]",
          scope="regime (a) paper-noise is the verdict; every other regime is reported; each "
                "architecture's searched frontier (its hand grid where none is stored) on the "
                "study's held-out seeds",
          threshold=0,
          reason="'A is better than B' means A's frontier dominates B's over the common effort "
                 "range: one-sided paired tests, Holm-corrected over every comparison of the "
                 "report",
          figures=("frontier_a.png", "frontier_b.png", "frontier_c.png",
                   "fig06_noise_attitude_error.png", "fig09_mpc_vs_hybrid.png")),
    Claim(id="C6",
          statement="formation tracking under noise holds",
          decide=_c6,
          quantity="formation RMS error [m]",
          scope="paper-noise, hybrid at the scenario's tuning",
          threshold=0.2,
          reason="the paper keeps the formation under noise (Fig. 7); 0.2 m is 10-14 % of the "
                 "spacing",
          figures=("fig07_formation_noise.png", "fig08_phase_portrait.png")),
    Claim(id="C7",
          statement="the hybrid controller tracks better than PID under disturbance",
          decide=_c7,
          quantity="paired difference attitude PID (tube-matched) - hybrid of the RMS position "
                   "error at the scenario tunings [m]",
          scope="paper-noise; the attitude controllers under the hybrid's own outer loop "
                "(the PD on the error, the attitude PID) over their frontiers; the PID "
                "cascade has its own position loop and is not compared",
          threshold=0,
          reason="better = the hybrid's position-error frontier dominates each PID family's over "
                 "the common effort range, paired seeds",
          figures=("frontier_a.png", "fig11_hybrid_vs_pid.png")),
    Claim(id="C8",
          statement="inter-agent distances stay nearly uniform",
          decide=_c8,
          quantity="max CV of the neighbour distances",
          scope="paper-nominal (n = 1) and paper-noise (n seeds)",
          threshold=0.05,
          reason="the paper: the distances stay nearly uniform; 5 % of the spacing",
          figures=("fig15_distances.png",)),
)


def evaluate(rows: list[dict]) -> list[dict]:
    """``claims.json``'s entries from the per-run table's rows alone."""
    out = []
    for c in CLAIMS:
        st, holds, measured = c.decide(rows, c)
        out.append({"id": c.id, "statement": c.statement, "holds": bool(holds),
                    "measured": measured, "quantity": c.quantity, "mean": _num(st["mean"]),
                    "ci95": [_num(st["low"]), _num(st["high"])], "n_seeds": int(st["n"]),
                    "scope": c.scope, "threshold": {"value": c.threshold, "reason": c.reason},
                    "figures": [f"figures/{f}" for f in c.figures]})
        out[-1]["verdict"] = verdict_line(out[-1])  # one line, cut from the measurements
    return out


def _num(v) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


#: the longest one-line verdict (characters) cut from a claim's measurements
_LINE = 150


def _unbracketed(text: str) -> str:
    """``text`` without its parenthesised asides (`` (...)`` after a space, nested ones
    too; ``abs(x)`` stays)."""
    out: list[str] = []
    depth = 0
    for i, ch in enumerate(text):
        if ch == "(" and (depth or i == 0 or text[i - 1] == " "):
            depth += 1
        elif ch == ")" and depth:
            depth -= 1
        elif not depth:
            out.append(ch)
    return " ".join("".join(out).split()).replace(" ,", ",").replace(" :", ":")


#: words that carry a failing claim's reason
_NEGATIVE = re.compile(r"\b(not|neither|fails?|lost|dominates)\b")


def verdict_line(claim: dict) -> str:
    """A claim's verdict in one line (its ``verdict`` field, which :func:`evaluate` sets):
    the field where the claim has one, else cut from what was measured: the first clause
    (of the ``; ``- and sentence-separated ones) that gives a failing claim's reason, or a
    holding claim's first clause, without its asides, from its last heading on (``...:
    x``) when long, and cut at a word near :data:`_LINE` characters (the full text stays
    in the details)."""
    if claim.get("verdict"):
        return " ".join(str(claim["verdict"]).split())
    clauses = [c.strip() for c in re.split(r"; |\. (?=[A-Z])", _unbracketed(claim["measured"]))
               if c.strip()]
    pick = clauses[0] if clauses else ""
    if not claim["holds"]:
        pick = next((c for c in clauses if _NEGATIVE.search(c)), pick)
    if len(pick) > _LINE and ": " in pick:
        pick = pick.split(": ", 1)[1]
    if len(pick) <= _LINE:
        return pick
    return pick[:_LINE].rsplit(" ", 1)[0].rstrip(",:;") + " ..."


# ------------------------------------------------------------------- the result tables

def frontier_tables(rows: list[dict]) -> dict:
    """Per regime: every fixed architecture's and the hybrid's frontier (attitude error
    against RMS torque rate) and the verdict of the hybrid against each architecture."""
    out = {}
    for reg, (scen, _) in plan.REGIMES.items():
        fronts = {a.key: _front(rows, scen, a.key) for a in plan.ARCHS}
        pairs = [verdict("the hybrid", fronts["hybrid"], plan.arch(k).label, fronts[k],
                         family=_FAMILY.get()) for k in plan.FIXED]
        out[reg] = {"scenario": scen, "fronts": fronts, "verdicts": pairs}
    return out


def switching_table(rows: list[dict]) -> list[dict]:
    """Per regime and switching law: does its frontier beat the best fixed controller's
    anywhere (a point better than every fixed tuning of no more effort, paired), and does
    it dominate the random time share (the null)?"""
    out = []
    for reg, (scen, _) in plan.REGIMES.items():
        fixed = pareto([p for k in plan.FIXED for p in _front(rows, scen, k)])
        null = _front(rows, scen, "sw_random")
        for k in ("hybrid", "sw_constraint", "sw_disturbance", "sw_random"):
            front = _front(rows, scen, k)
            fam = _FAMILY.get()
            beat = beats_envelope(front, fixed, family=fam)
            vs_null = dominance(null, front, family=fam) if k != "sw_random" else None
            out.append({"regime": reg, "scenario": scen, "law": plan.arch(k).label,
                        "points": len(front), "beats_fixed": beat,
                        "null_dominates": None if vs_null is None else vs_null["dominates"],
                        "dominates_null": None if k == "sw_random" else
                        dominance(front, null, family=fam)["dominates"]})
        null_at = _sel(rows, run=f"null_{reg}")
        if null_at:
            own = plan.arch("hybrid").default_tuning
            hyb = [r for r in rows if r["scenario"] == scen and r["arch"] == "hybrid"
                   and r["tuning"] == own]
            a = {"by_seed": {r["seed"]: r for r in hyb}}
            b = {"by_seed": {r["seed"]: r for r in null_at}}
            out.append({"regime": reg, "scenario": scen, "law": "hybrid vs random at its share",
                        "share": null_at[0]["tuning"], "att": paired(a, b, "att"),
                        "dtau": paired(a, b, "dtau")})
    return out


def judge(rows: list[dict]) -> tuple[list[dict], dict, list[dict], dict]:
    """The claims, the frontier tables and the switching table with every paired
    comparison they make in one family under Holm's correction (:class:`stats.Family`):
    evaluated once to register the comparisons, then again to decide them. Returns
    ``(claims, tables, switching, family)``, ``family`` saying how many comparisons the
    correction covered."""
    fam = Family()
    token = _FAMILY.set(fam)
    try:
        evaluate(rows), frontier_tables(rows), switching_table(rows)
        fam.close()
        claims, tables, switching = evaluate(rows), frontier_tables(rows), switching_table(rows)
    finally:
        _FAMILY.reset(token)
    return claims, tables, switching, {"method": "Holm", "alpha": fam.alpha,
                                       "comparisons": fam.size}


def _tried(p: dict, x: str = "dtau", y: str = "att") -> Tried:
    """A frontier point (:func:`points`) as the search's :class:`Tried` (per seed)."""
    return Tried(json.loads(next(iter(p["by_seed"].values())).get("overrides") or "{}"),
                 {s: (r[x], r[y]) for s, r in p["by_seed"].items()})


def convergence_table(rows: list[dict]) -> list[dict]:
    """Per regime and architecture: how its frontier was found (stored search: its
    evaluations, frontier size, certificate on the training seeds), and on the study's
    seeds the cheap check (one joint move around each frontier point: how many beat the
    frontier, :func:`search.beats`) and the hand tunings (how many beat it by more than
    2 % in both error and effort, :func:`search.beats_both`)."""
    out = []
    for reg, (scen, _) in plan.REGIMES.items():
        for a in plan.archs():
            if a.key not in plan.searched():  # the NMPC: run at the MPC's tunings, not found
                continue
            rec = plan.stored_search(reg, a.key)
            front = [_tried(p) for p in _front(rows, scen, a.key)]
            checks = [_tried(p) for p in points(rows, scen, a.key, roles=("check",))]
            hand = [_tried(p) for p in points(rows, scen, a.key, roles=("hand",))]
            beaten = [c for c in checks if beats(c, front) is not None]
            by_hand = [h for h in hand if beats_both(h, front)]
            out.append({
                "regime": reg, "scenario": scen, "arch": a.key, "label": a.label,
                "searched": rec is not None,
                "evaluations": rec["evaluations"] if rec else 0,
                "front_size": rec["front_size"] if rec else len(front),
                # the certificate's own outcome (older records: their `converged`)
                "certified": rec.get("certified", rec["converged"]) if rec else None,
                # 0 for a search stored before its certificate moved every knob far
                "far_moves": rec.get("certificate_reach", 0) if rec else 0,
                # the hand tuner's attack rounds' best margins (none in older records)
                "attacks": [*rec.get("attack_margins", []),
                            *rec.get("stored_attack_margins", [])] if rec else [],
                "failed_in_search": rec["failed"] if rec else 0,
                "validation_lost": (rec.get("validation") or {}).get("lost") if rec else None,
                "points": len(front), "checks": len(checks), "checks_beating": len(beaten),
                "hand": len(hand), "hand_beating": len(by_hand),
                "hand_beating_tunings": [plan.tuning_label(h.overrides) for h in by_hand],
                # how close the best hand tuning comes: the factor it could be made worse
                # in both error and effort and still beat the frontier (search.both_margin)
                "hand_margin": max((math.expm1(both_margin(h, front)) for h in hand),
                                   default=None) if front else None,
                "converged": rec is not None and bool(rec["converged"]) and not beaten
                and not by_hand,
            })
    return out


def failed_runs(rows: list[dict]) -> list[dict]:
    """Every failed run of the study with its cause (the table's ``error``)."""
    return [{k: r.get(k, "") for k in ("regime", "scenario", "arch", "role", "tuning", "seed",
                                       "error")}
            for r in rows if r.get("status") == "failed"]


def compute_table(rows: list[dict]) -> list[dict]:
    """Per architecture, its measured CPU cost per agent-step over its frontier sweeps'
    runs: the median and the largest run's (a batched run's cost is its batch's share:
    the worst single step is not measured)."""
    out = []
    for a in plan.archs():
        v = [r["cpu_us_per_agent_step"] for r in rows if r["arch"] == a.key
             and r.get("source") == "sweep" and math.isfinite(r.get("cpu_us_per_agent_step",
                                                                    math.nan))]
        if v:
            out.append({"arch": a.key, "label": a.label, "runs": len(v),
                        "median_us": float(np.median(v)), "max_us": float(np.max(v))})
    return out
