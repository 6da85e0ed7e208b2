"""The study's report: ``REPORT.md`` and ``report.html`` open with the answer - one
paragraph and the claims table, one line per claim with its verdict - and give the details
after it: the frontier figures, the dominance verdicts, the switching-law table, each claim
with everything measured for it, the fallback log, the fault envelope and the runs.
Rendering only: every number comes from the per-run table (through
:mod:`studies.paper.claims`) or the fault envelope."""

from __future__ import annotations

import math
from pathlib import Path

from . import plan
from .claims import _LINE, verdict_line  # noqa: F401 - re-exported (the opening's tests)

__all__ = ["answer", "dominance_rows", "switching_rows", "verdict_line", "write_reports"]

def answer(claims: list[dict], seeds: int, quick: bool) -> str:
    """The report's opening paragraph: how many of the claims hold, which, and which do
    not, with what they state, and on what the verdicts rest."""
    held = [c for c in claims if c["holds"]]
    failed = [c for c in claims if not c["holds"]]
    q = " (--quick: fewer seeds and grid points)" if quick else ""
    text = (f"In our reproduction {len(held)} of the paper's {len(claims)} claims hold"
            + (f" ({', '.join(c['id'] for c in held)})" if held else ""))
    if failed:
        text += (f" and {len(failed)} do not: " + "; ".join(
            f"{c['id']}, {c['statement']}" for c in failed))
    return (text + f". The verdicts rest on frontiers of every architecture over its tunings "
            f"in {len(plan.REGIMES)} regimes, {seeds} paired seeds per tuning{q}, each "
            f"seed one independent copy of the paper's 4-agent formation, and on the detail "
            f"runs; "
            f"the table says each in one line, the sections after it give the figures and "
            f"every number.")


def _d(st: dict, scale: float = 1.0, digits: str = ".3g") -> str:
    if not st or st.get("n", 0) == 0 or not math.isfinite(st["mean"]):
        return "-"
    if st["n"] == 1 or not math.isfinite(st["low"]):
        return f"{scale * st['mean']:{digits}} (n = 1)"
    return (f"{scale * st['mean']:{digits}} [{scale * st['low']:{digits}}, "
            f"{scale * st['high']:{digits}}]")


def dominance_rows(tables: dict) -> tuple[list[str], list[list[str]]]:
    """One row per regime and pair: the verdict, the common effort range and the paired
    differences (hybrid - other at the compared points, 95 % CI)."""
    rows = []
    for reg, t in tables.items():
        for v in t["verdicts"]:
            rng = v["a_over_b"]["range"]
            comp = "; ".join(f"{c['b']}: {c['a']} {_d(c['diff'], 1e3)}"
                             for c in v["a_over_b"]["compared"]) or "-"
            back = "; ".join(f"{c['b']}: {c['a']} {_d(c['diff'], 1e3)}"
                             for c in v["b_over_a"]["compared"]) or "-"
            rows.append([reg, v["b"], v["text"],
                         "-" if rng is None else f"{rng[0]:.3g} .. {rng[1]:.3g}", comp, back])
    return (["regime", "against", "verdict (frontiers, attitude error vs RMS torque rate)",
             "common effort range [N m/s]",
             "hybrid point of no more effort vs each of its frontier points: hybrid - other "
             "[mrad], 95 % CI", "its points vs the hybrid's: other - hybrid [mrad]"], rows)


def switching_rows(table_: list[dict]) -> tuple[list[str], list[list[str]]]:
    rows = []
    for s in table_:
        if "share" in s:
            rows.append([s["regime"], s["law"], s["share"], "-", "-",
                         f"att {_d(s['att'], 1e3)} mrad, torque rate {_d(s['dtau'])} N m/s"])
            continue
        beat = "; ".join(f"{b['tuning']} beats {b['rival']} by {_d(b['diff'], 1e3)} mrad"
                         for b in s["beats_fixed"])
        rows.append([s["regime"], s["law"], str(s["points"]),
                     f"yes: {beat}" if beat else "no",
                     "-" if s["dominates_null"] is None else
                     ("dominates the null" if s["dominates_null"] else
                      "the null dominates it" if s["null_dominates"] else "neither dominates"),
                     "-"])
    return (["regime", "switching law", "frontier points / share", "beats the best fixed "
             "controller (a point better than every fixed tuning of no more effort, paired)",
             "against the random time share (the null), frontiers", "paired difference "
             "hybrid - random at the hybrid's share"], rows)


def _events_rows(events: list[dict]) -> tuple[list[str], list[list[str]]]:
    groups: dict[tuple, list] = {}
    for e in events:
        if e["cause"] != "clip":
            groups.setdefault((e["run"], e["cause"]), []).append(e)
    rows = [[run, cause, str(len(v)), str(len({e["seed"] for e in v})),
             f"{min(e['t'] for e in v):.4g} .. {max(e['t'] for e in v):.4g}",
             ", ".join(sorted({str(e["agent"]) for e in v})),
             ", ".join(sorted({e["block"] for e in v}))]
            for (run, cause), v in sorted(groups.items())]
    return ["run", "cause", "events", "seeds", "t [s]", "agents", "block"], rows


def _eta(v, d: str = ".4g") -> str:
    return "-" if v is None else f"{v:{d}}"


def fault_rows(env: dict) -> tuple[list[str], list[list[str]]]:
    """One row per configuration and rotor of the fault envelope under noise."""
    from .fault import limit_text

    lim = env["limits"]
    rows = [[e["label"], str(e["rotor"]), limit_text(e), _lost(e),
             "-" if e["eta_min"] is None else f"{e['eta_min'] - lim[e['rotor']]['physical']:+.4f}",
             "-" if e["eta_min"] is None else f"{e['eta_min'] - lim[e['rotor']]['box']:+.4f}",
             ", ".join(f"{p['eta']:.4g}: {p['p_survive']:.0%}" for p in e["points"]),
             f"{e['wall_time_s']:.0f}"] for e in env["envelopes"]]
    return (["configuration", "rotor", "smallest surviving eta (every seed keeps its vehicles"
             + (f"; with fewer than {_limit_seeds()} seeds the survival probability's interval "
                f"there" if env["seeds"] < _limit_seeds() else "") + ")",
             "largest eta losing a seed (seeds surviving there)", "minus physical limit",
             "minus box limit",
             "evaluated eta: share of seeds surviving",
             "wall time of its bisection [s] (side by side with the others on one pool)"], rows)


def _limit_seeds() -> int:
    from .fault import LIMIT_SEEDS

    return LIMIT_SEEDS


def _lost(e: dict) -> str:
    """The largest eta losing a seed, with how many seeds kept their vehicles there."""
    if e.get("eta_lost") is None:
        return "-"
    p = next((p for p in e["points"] if p["eta"] == e["eta_lost"]), None)
    n = e["limit"]["seeds"] if e.get("limit") else None
    return _eta(e["eta_lost"]) + ("" if p is None or n is None or "survived" not in p
                                  else f" ({p['survived']}/{n})")


def _find(env: dict, controller: str, key: str, value, rotor: int = 0) -> dict | None:
    return next((e for e in env["envelopes"] if e["controller"] == controller
                 and e["rotor"] == rotor and e["overrides"].get(key) == value), None)


def fault_findings(env: dict) -> list[str]:
    """The fault section's text: the budget, the three limits, the offset-free finding of
    D22 and its closed form, and what allocation with a known and an estimated
    efficiency reach, every number from ``env`` (the run) or computed."""
    from .fault import BUDGETS

    full, cf = BUDGETS["full"], env["closed_form"]
    rotors = sorted({e["rotor"] for e in env["envelopes"]})
    lim = env["limits"][rotors[0]] if rotors else env["limits"][0]
    out = [f"Each configuration's smallest efficiency of the faulty rotor at which every one "
           f"of {env['seeds']} seeds keeps all its vehicles (a formation loss does not count),"
           f" bisected to {env['tol']:g} with {env['after_fault_s']:g} s of flight after the "
           f"fault at t = {env['t_fault_s']:g} s, under the paper's noise (sigma = "
           f"{env['noise_sigma']} rad/s^2 from t = 0), rotor {', '.join(map(str, rotors))} of "
           f"agent {env['agent']} (budget `{env['budget']}`). The full form, `hycosim study "
           f"fault`, uses {full['seeds']} seeds, {full['after']:g} s after the fault, "
           f"{full['tol']:g} and rotors {', '.join(map(str, full['rotors']))}."
           + (" A smaller budget can only flatter a configuration: fewer seeds and shorter "
              "flights find fewer losses, so its smallest eta lies at or below the full "
              "form's, within the tolerances (the estimated-efficiency allocation, with its "
              "adaptation transient, is the most sensitive)." if env["budget"] != "full" else "")
           + (f" Every run had `--set` {_sets(env['sets'])} beneath each configuration's own "
              f"keys." if env.get("sets") else "")
           + _interval_note(env),
           f"Three limits per rotor (components.quadrotor.trim.fault_limits, D22): physical "
           f"m g / (4 t_max) = {lim['physical']:.4f} (the rotors' own limit with a "
           f"fault-aware allocation), box {lim['box']:.4f} (the controllers' torque box with "
           f"the plain mixer), tightened {_eta(lim['tightened'])} (the tube's nominal bounds "
           f"U - K Z with the plain mixer)."]
    old = env["before_fix"]
    out.append(f"Offset-free finding: before the fix (docs/decisions.md D22; recorded, that "
               f"tube no longer exists) the offset-free tube lost control at eta "
               f"{old['tube']:g} and the hybrid at {old['hybrid']:g}, against the closed form "
               f"1/(1 + (tau_yaw - (K Z)_yaw) / (C m g / 4)) = 1/(1 + "
               f"({cf['yaw_bound_Nm']:.6f} - {cf['yaw_margin_Nm']:.6f}) / "
               f"{cf['yaw_per_rotor_Nm']:.6f}) = {cf['tightened']:.5f}: its nominal input "
               f"had to cancel the fault's yaw trim C (m g / 4)(1/eta - 1) inside U - K Z. "
               f"Now the estimate enters through a steady-state target on the full box "
               f"(D22), and the nominal problem on the deviation is tightened by K Z only.")
    mpc = _find(env, "mpc", "controller.offset_free", True)
    for ctrl, name in (("tube", "offset-free tube"), ("hybrid", "offset-free hybrid")):
        e = _find(env, ctrl, "controller.offset_free", True)
        if e is None or mpc is None or e["eta_min"] is None or mpc["eta_min"] is None:
            continue
        d = e["eta_min"] - mpc["eta_min"]
        same = ("the same within the bisection tolerance" if abs(d) <= env["tol"] + 1e-12
                else f"{'above' if d > 0 else 'below'} MPC's by {abs(d):.4g}")
        out.append(f"The {name} keeps control down to eta {_limit(e)}, offset-free "
                   f"MPC down to {mpc['eta_min']:.4g}: {same} ({cf['tightened'] - e['eta_min']:.4f}"
                   f" below the old tube's closed-form limit, "
                   f"{e['eta_min'] - lim['box']:+.4f} from the box limit).")
    for value, name in (("known", "known"), ("estimated", "estimated")):
        e = _find(env, "hybrid", "controller.allocation", value)
        if e is None:
            continue
        if e["eta_min"] is None:
            out.append(f"Fault-aware allocation with the {name} efficiency: a seed is lost "
                       f"already at the bracket's top.")
            continue
        out.append(f"Fault-aware allocation with the {name} efficiency (hybrid): every seed "
                   f"keeps its vehicles down to eta {_limit(e)}, "
                   f"{e['eta_min'] - lim['physical']:.4f} above the physical limit "
                   f"{lim['physical']:.4f} and {lim['box'] - e['eta_min']:.4f} below the box "
                   f"limit" + ("" if e.get("eta_lost") is None else
                               f"; at {e['eta_lost']:.4g} {_share(e, e['eta_lost'])} of the "
                               f"seeds do") + ".")
    return out


def _limit(e: dict) -> str:
    from .fault import limit_text

    return limit_text(e)


def _interval_note(env: dict) -> str:
    """Why a limit from fewer than LIMIT_SEEDS seeds carries an interval, and which."""
    from .fault import BUDGETS, INTERVAL_METHOD, LIMIT_SEEDS, survival_interval

    n = env["seeds"]
    if n >= LIMIT_SEEDS:
        return ""
    lo = survival_interval(n, n)[0]
    return (f" With {n} seeds (fewer than {LIMIT_SEEDS}) an eta at which every seed survives "
            f"is not a limit: it bounds the survival probability there only to "
            f"[{lo:.2f}, 1] ({INTERVAL_METHOD}), so each limit below is stated with that "
            f"interval (the full form, `hycosim study fault`, runs {BUDGETS['full']['seeds']}).")


def _share(e: dict, eta: float) -> str:
    return next(f"{p['p_survive']:.0%}" for p in e["points"] if p["eta"] == eta)


def _sets(sets: dict) -> str:
    return ", ".join(f"`{k}={v}`" for k, v in sets.items())


_METHOD = [
    "'A is better than B' means: A's frontier (tracking error against effort over A's "
    "tuning knobs) dominates B's over the effort range where both exist - every B frontier "
    "point there has an A tuning of no more mean effort with a lower error, the paired-seed "
    "95 % interval of the difference below 0. Seeds are paired: seed s gives agent i the "
    "noise stream 1000 s + i whatever the controller.",
    "Each architecture is swept over its tuning knobs on the grids of studies/paper/plan.py "
    "(their reasons are written there); the scenario's own tuning is one point of each grid.",
    "Deterministic runs (paper-nominal, paper-fault) are run once and reported as n = 1 "
    "without an interval.",
    "runs.csv / runs.parquet hold one row per run (scenario, controller, tuning, seed, every "
    "metric); claims.json recomputes from them alone (tests/e2e/test_study_claims.py checks it). "
    "events.csv lists every fallback, projection and clip of the detail runs with time, "
    "agent, block and cause.",
    "The Gauss-Newton NMPC (gyroscopic terms) runs batched over the fleet at the MPC's "
    "stored frontier tunings, on the seeds and in the regimes studies/paper/plan.py NMPC "
    "names (its label in the frontier figure says them), its iterations capped there: it "
    "costs some hundred times the MPC per agent-step (compute table), so it is drawn beside "
    "the MPC and costed, not judged and not searched. Fig. 4 shows it on the single-agent "
    "attitude error model.",
    "Regime (b): inside W a disturbance needs at most the tube's input margin, and the "
    "margin is below the bound, so the hard bounds themselves bind only in transients; "
    "what binds is the tube's tightened set. W covers the exogenous noise and gust, not the "
    "reference's acceleration nor the gyroscopic terms, which the realised w (from the "
    "trace) also contains: its share outside W is reported per run in C3.",
]


def provenance_rows(prov: dict, rows: list[dict], env: dict) -> tuple[list[str], list[list]]:
    """How the study was made, and each ``--set`` key with the runs whose own tuning (or
    fault configuration) sets that key themselves and so keep their value."""
    import json

    out = [[k, "-" if prov.get(k) is None else str(prov[k])]
           for k in ("hycosim", "command", "date", "python", "platform", "quick", "duration",
                     "fault")]
    for key, value in prov.get("set", {}).items():
        own = sum(key in json.loads(r.get("overrides") or "{}") for r in rows)
        cfg = sum(key in e["overrides"] for e in env["envelopes"])
        out.append([f"--set {key}", f"{value!r}: every run; "
                    f"{own} of {len(rows)} table rows and {cfg} of {len(env['envelopes'])} "
                    f"fault configurations set it themselves and keep their value"])
    if not prov.get("set"):
        out.append(["--set", "none"])
    c = prov.get("compute")
    if c:  # studies.paper.compute: the CPU of all the study's processes per agent-step
        out.append(["compute", f"{c['cpu_us_per_agent_step']:.3g} us of CPU per agent-step "
                    f"({c['cpu_s']:.0f} s of CPU, {c['what']}, over {c['agent_steps']:.4g} "
                    f"agent-steps; {c['wall_s']:.0f} s of wall time on {c['cpus']} CPUs, "
                    f"load average {c['load_average']})"])
        if c.get("phases_cpu_s"):  # where that CPU went (studies.paper.compute.Phases)
            out.append(["compute by phase", "; ".join(
                f"{k}: {v:.1f} s" for k, v in c["phases_cpu_s"].items())])
    return ["", ""], out


def challenge_blocks(challenges: list[dict]) -> list:
    """The stored hand tuners' attacks (``hycosim study challenge``) on the frontiers
    stored now; one on a frontier searched since is left out, and said."""
    from hycosim.studies.report_render import Para, Table

    from .challenge import CONFIRM, CONFIRM_SEEDS

    if not challenges:
        return []
    now = [c for c in challenges if c["current"]]
    stale = len(challenges) - len(now)
    text = ("A hand tuner with more freedom than the table's hand tunings (hycosim study "
            "challenge: the hand tunings, every knob of every frontier point moved far and "
            "near, joint moves, the MPC's weights apart by decades, the hybrid's guard over "
            f"its range, then a hill climb), on the study's seeds; its {CONFIRM} best tunings "
            f"and the frontier are run again on seeds {CONFIRM_SEEDS[0]}-{CONFIRM_SEEDS[-1]}, "
            "which neither the search nor the climb chose on: the climb also fits the study "
            "seeds' noise, the confirmed margin is what it really gains. A frontier holds "
            "when the confirmed margin is at most 2 %."
            + (f" {stale} stored challenge(s) attacked a frontier searched since and are not "
               "shown." if stale else ""))
    rows = [[c["regime"], plan.arch(c["arch"]).label, c["evaluated"], c["beating"],
             "-" if c["best_margin"] is None else f"{100 * c['best_margin']:+.2f} %",
             "-" if c["confirmed_margin"] is None else f"{100 * c['confirmed_margin']:+.2f} %",
             "-" if c["confirmed_margin"] is None else
             "yes" if c["confirmed_margin"] <= 0.02 else "**no**", c["best"] or "-"]
            for c in now]
    if not now:
        return [Para(text)]
    return [Para(text), Table(["regime", "architecture", "tunings tried",
                               "beating by > 2 % in both (study seeds)",
                               "best margin (study seeds)", "confirmed margin",
                               "frontier holds", "best tuning"], rows)]


def search_blocks(search: dict) -> list:
    """How the frontiers were found: the searches (stored), their convergence figure, the
    check on the study's seeds and the hand tunings, per regime and architecture; every
    failed run with its cause; the family of comparisons."""
    from hycosim.studies.report_render import Figure, Heading, Para, Table

    from .plan import TRAIN_SEEDS

    meta = search.get("meta", {})
    conv = search["convergence"]
    fam = search["family"]
    searched = sum(c["searched"] for c in conv)
    val = meta.get("validation_seeds")
    text = (f"Every frontier is found by search (hycosim study tune: optuna's multi-objective "
            f"TPE, then a pattern search from the frontier's shape points along its tangent, "
            f"over every knob of the architecture; the hybrid and the switching laws start "
            f"from the frontiers of the controllers they switch between), on the training "
            f"seeds {list(meta.get('train_seeds', TRAIN_SEEDS))}; a tuning that loses control "
            f"on one of them is a failed evaluation"
            + (f", and the frontier's candidates are run again on the validation seeds "
               f"{val[0]}-{val[-1]} (one that loses control there is dropped)" if val else "")
            + f". It is reported here on the study's own seeds, which the search never ran: "
            f"{searched} of {len(conv)} (regime, architecture) pairs have a stored search; "
            f"the others run their hand grid and say so. Between two stored points the "
            f"frontier is the power law through them (error against effort falls about as "
            f"1 / effort; the straight chord lies above such a curve and made tunings on it "
            f"seem better), and the stored points are the fewest whose curve passes within "
            f"{100 * meta.get('store_tol', 0.01):g} % of every frontier point of the search. "
            f"A frontier counts as converged when its search's certificate held on the "
            f"training seeds (nothing its sampler, a one-knob move by 1.5 or a joint move "
            f"proposed beat it by 2 % with a paired interval; in the searches marked 'far', "
            f"nor a move of one knob to either end of its range or a decade away; in those "
            f"marked 'attacked', the search ended with rounds of the hand tuner's attack of "
            f"the challenges below, on the training seeds, its tunings joining the search, "
            f"and then on the stored points on the training and validation seeds, its "
            f"tunings joining them, until a round beat it by no more than 2 %: the number "
            f"of rounds and the last one's best margin are shown), "
            f"no joint "
            f"move around one of its points beats it on the study's seeds, and no hand tuning "
            f"beats it by more than 2 % in "
            f"both error and effort (checked for {' and '.join(plan.CHECKED)}, the "
            f"frontiers the answer rests on; 'best' is how far the best hand tuning lies "
            f"below (+) or above (-) the frontier in both at once). Every paired comparison "
            f"of this report "
            f"({fam['comparisons']}) is one family under {fam['method']}'s correction at "
            f"{100 * fam['alpha']:.0f} % family-wise.")
    rows = [[c["regime"], c["label"], "search" if c["searched"] else "hand grid",
             c["evaluations"] or "-", c["front_size"],
             {None: "-", True: "held", False: "**failed**"}[c["certified"]]
             + (" (far)" if c.get("far_moves") else "")
             + (f"; attacked {len(c['attacks'])}x, last {100 * c['attacks'][-1]:+.1f} %"
                if c.get("attacks") else ""),
             "-" if c.get("validation_lost") is None else c["validation_lost"],
             f"{c['checks_beating']} of {c['checks']}" if c["checks"] else "-",
             f"{c['hand_beating']} of {c['hand']}" + (
                 f" ({'; '.join(c['hand_beating_tunings'][:2])})"
                 if c["hand_beating"] else "")
             + (f"; best {100 * c['hand_margin']:+.1f} %" if c.get("hand_margin") is not None
                else "") if c["hand"] else "-",
             "yes" if c["converged"] else "**no**"] for c in conv]
    failed = search["failed"]
    compute = Table(["architecture", "runs", "median CPU per agent-step [us]",
                     "largest run's [us]"],
                    [[c["label"], c["runs"], f"{c['median_us']:.3g}", f"{c['max_us']:.3g}"]
                     for c in search["compute"]])
    out = [Heading("How the frontiers were found"), Para(text),
           Figure("figures/search_convergence.png", "the searches' hypervolume against "
                  "evaluations (training seeds)"),
           Table(["regime", "architecture", "frontier", "evaluations", "frontier size",
                  "certificate (training)", "candidates lost on validation",
                  "checks beating (study seeds)",
                  "hand tunings beating by > 2 % in both", "converged"], rows),
           *challenge_blocks(search.get("challenges") or []),
           Heading("Compute: each controller's cost per agent-step"),
           Para("Measured in the frontier sweeps (seeds batched as one fleet, the batch's CPU "
                "time shared among its runs), beside the frontiers: what a point of a frontier "
                "costs to run."), compute,
           Heading("Failed runs")]
    if failed:
        out.append(Table(["regime", "scenario", "architecture", "role", "tuning", "seed",
                          "cause"],
                         [[f[k] for k in ("regime", "scenario", "arch", "role", "tuning",
                                          "seed", "error")] for f in failed]))
    else:
        out.append(Para("None: every run of the study finished."))
    return out


def write_reports(out: Path, claims: list[dict], tables: dict, switching: list[dict],
                  events: list[dict], env: dict, fault_note: str, seeds: int, quick: bool,
                  prov: dict, rows: list[dict],
                  animation: tuple[Path, str] | None, search: dict | None = None) -> None:
    """``REPORT.md`` and ``report.html`` into ``out``, from one list of blocks
    (:mod:`studies.report_render`): the answer and the one-line claims table first, then
    the details (the noisy run's animation on the page, the frontiers, the claims in
    full: a table in Markdown, each beside its figures on the page)."""
    from hycosim.studies.report_render import (
        Bullets,
        Figure,
        Heading,
        Only,
        Panel,
        Para,
        Table,
        html,
        markdown,
        provenance_blocks,
    )

    title = "The paper study: frontiers, switching laws, claims"
    en, fnote = fault_rows(env), fault_findings(env)
    pv = provenance_rows(prov, rows, env)[1]
    blocks: list = [Heading(title, 1), Para(answer(claims, seeds, quick)),
                    Table(["claim", "verdict", "in one line"],
                          [[f"**{c['id']}** {c['statement']}",
                            "holds" if c["holds"] else "**does not hold**", verdict_line(c)]
                           for c in claims]),
                    Heading("Details")]
    if animation is not None:
        blocks.append(Only("html", [Figure(str(Path(animation[0]).relative_to(out)),
                                           animation[1])]))
    blocks += [Heading("Frontiers"),
               *(Figure(f"figures/frontier_{r}.png", f"frontiers {plan.REGIMES[r][1]}")
                 for r in tables),
               Heading("Dominance verdicts (the hybrid against every fixed architecture)"),
               Table(*dominance_rows(tables)), Heading("Switching laws"),
               Table(*switching_rows(switching)),
               *(search_blocks(search) if search is not None else []),
               Heading("Claims in detail")]
    blocks.append(Only("md", [Table(
        ["claim", "holds", "measured", "scope", "figures"],
        [[f"**{c['id']}** {c['statement']}", "yes" if c["holds"] else "**no**", c["measured"],
          c["scope"], ", ".join(f"[{Path(p).name}]({p})" for p in c["figures"])]
         for c in claims])]))
    blocks.append(Only("html", [Panel(
        [Para(f"**{c['id']}** {c['statement']}"),
         Para("holds" if c["holds"] else "does not hold", "holds" if c["holds"] else "fails"),
         Para(c["measured"], "measured")],
        [Figure(p, f"{c['id']}: {Path(p).name}") for p in c["figures"]
         if not Path(p).name.startswith("frontier")], id=c["id"]) for c in claims]))
    blocks += [Heading("Fallbacks, projections by cause (detail runs)"),
               Table(*_events_rows(events)),
               Heading("Fault envelope under noise"), Para(fnote[0]), Table(*en),
               *(Para(f) for f in fnote[1:]),
               Figure("figures/fig13_fault_envelope.png", "Fig. 13: the fault envelope under "
                      "noise"),
               Heading("Method"), Bullets([*_METHOD, fault_note]),
               *provenance_blocks(prov, extra=[f"{k}: {v}" for k, v in pv
                                               if k not in ("hycosim", "command", "date",
                                                            "python", "platform")]),
               Only("md", [Figure(p, c["id"]) for c in claims for p in c["figures"]
                           if not Path(p).name.startswith("frontier")])]
    (out / "REPORT.md").write_text(markdown(blocks))
    (out / "report.html").write_text(html(blocks, title, root=out), encoding="utf-8")
