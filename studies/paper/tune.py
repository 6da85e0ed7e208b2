"""``hycosim study tune``: every architecture's frontier in every regime by search, on
training seeds, stored as data that ``hycosim study paper`` evaluates on held-out seeds.

Per regime and architecture the search (:func:`studies.paper.search.search`) runs on
:data:`TRAIN_SEEDS` (disjoint from the study's :data:`studies.paper.plan.SEEDS`, which
are held out for the report), starting from the scenario's own tuning (and, for the
hybrid and the switching laws, from the frontiers of the controllers they switch
between, :func:`anchors`); a tuning that loses control on a training seed is a failed
evaluation. Its frontier is then challenged (:func:`studies.paper.search.certify`), its
candidates re-run on :data:`VALIDATION_SEEDS` (a tuning that loses control there, or
falls off the frontier of both seed sets' means, is dropped: four seeds let a fragile
tuning through), and stored as the fewest points whose curve passes within
:data:`STORE_TOL` of the rest (:func:`studies.paper.search.simplify`, at most
:data:`KEEP`), with the search's hypervolume history, its evaluations and failures, the
validation and the certificate's outcome, in ``tunings.toml``
(:func:`write_tunings`; the shipped copy is ``studies/paper/tunings.toml``, read by
:func:`load_tunings`). Evaluations run through the sweep's own batch runner
(:func:`studies.sweep.execute.run_batch`: each call's tunings as a few fleets of tuning
groups, one per worker, :class:`Evaluator`), on a local pool of worker processes kept for
the whole search, or on Dask.
"""

from __future__ import annotations

import functools
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from hycosim.automaton.exceptions import ParameterError

from . import plan
from .challenge import challenge_front, grid
from .evaluator import Evaluator
from .plan import LAW_LEVELS, TRAIN_SEEDS, VALIDATION_SEEDS, knobs, searched

if TYPE_CHECKING:
    from hycosim.studies.controllers import Knob
from .search import (
    COORDINATE_KNOBS,
    SearchResult,
    Tried,
    _key,
    both_margin,
    certify,
    pareto_front,
    polish,
    search,
    simplify,
    thin,
)

__all__ = ["BUDGETS", "KEEP", "STORE_TOL", "Evaluator", "anchors", "tune", "write_tunings"]

#: The most frontier points stored per architecture and regime, and how close their curve
#: must pass to every frontier point left out (relative, in both effort and error:
#: :func:`studies.paper.search.simplify`); the candidates validated are those of half
#: that tolerance, at most three times as many.
KEEP = 10
STORE_TOL = 0.01
#: Search budgets: evaluations per architecture and regime (``base`` plus ``per_knob``
#: for each of its knobs, at most ``cap``; a switching law other than the paper's at most
#: ``law_cap``; the anchors of :func:`anchors` on top), the batch, the polish's walkers,
#: the certificate's anchors (single moves by 1.5), its far anchors (every knob to its
#: range's ends and a decade away: :func:`studies.paper.search.reach_moves`; ``reach`` of
#: them, ``reach_small`` in a space of at most four knobs, where each costs few), joint moves
#: per shape point and sampler proposals, and how many certificate rounds a search may
#: take (a beaten frontier absorbs its challengers, is polished from them for at most
#: ``refine`` evaluations and is challenged again; the last round's outcome is the one
#: stored, its challengers absorbed too). Six rounds: (b)'s MPC, beaten after four, is
#: certified in its fifth. Then, for the architectures of :data:`ATTACKED`, at most
#: ``attack`` rounds of the hand tuner's attack (:func:`studies.paper.challenge
#: .challenge_front` on the training seeds) on the frontier as it would be stored: its
#: evaluations join the search, which is polished from the tunings that beat it, until
#: an attack no longer beats it by more than 2 % in both error and effort; the certificate
#: once more on the frontier the attacks left; and up to ``attack`` rounds of the attack
#: on the stored points on the training and validation seeds (:func:`attack_stored`).
BUDGETS = {"full": {"base": 80, "per_knob": 30, "cap": 320, "law_cap": 160, "batch": 12,
                    "walkers": 6, "anchors": 3, "reach": 3, "reach_small": KEEP,
                    "proposals": 8, "joint": 2, "rounds": 6, "refine": 48, "attack": 6},
           "quick": {"base": 24, "per_knob": 0, "cap": 24, "law_cap": 24, "batch": 12,
                     "walkers": 2, "anchors": 2, "proposals": 0, "joint": 0, "rounds": 1}}

#: The architectures whose search ends with the hand tuner's attack (the two the study's
#: verdicts compare): on regime d's and e's MPC the study's attack beat a frontier the
#: certificate had passed by 17-19 % at its cheap end, on b's, d's and e's hybrid by 4-6 %.
ATTACKED = ("mpc", "hybrid")

def tune(out: Path, *, regimes: Sequence[str] | None = None, archs: Sequence[str] | None = None,
         budget: str = "full", workers: int | None = None, dask: str | None = None,
         sets: dict | None = None, seed: int = 0,
         progress: Callable[[str], None] | None = None) -> dict:
    """Search every (regime, architecture) and write ``out/tunings.toml``.

    An ``out/tunings.toml`` already there with the same seeds, budget, sampler seed and
    storage rule is updated in place: the (regime, architecture) pairs searched replace
    their records, the others stay (so the regimes can be searched one at a time);
    ``meta.time`` holds per regime its searches (the architectures, the wall time here
    and the CPU time of the runs), a search of some architectures beside the others'.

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
    meta = {"train_seeds": list(TRAIN_SEEDS), "validation_seeds": list(VALIDATION_SEEDS),
            "budget": budget, "sampler_seed": seed, "keep": KEEP, "store_tol": STORE_TOL}
    result: dict = {"meta": dict(meta), "regimes": {}}
    path = out / "tunings.toml"
    if path.is_file():  # a search of some regimes or archs updates the file in place
        old = plan.load_tunings(path)
        if {k: old.get("meta", {}).get(k) for k in meta} == meta:
            result = {"meta": {**old["meta"], **meta}, "regimes": old.get("regimes", {})}
            say(f"updating {path}: the other records it holds are kept")
    times = result["meta"].setdefault("time", {})
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    try:
        for r in regimes:
            scen = plan.REGIMES[r][0]
            t_r, cpu_r = time.perf_counter(), ev.cpu_s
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
                starts = [start, *anchors(r, a, start, space, result["regimes"].get(r, {}))]
                n = min(b["base"] + b["per_knob"] * len(space),
                        b["law_cap"] if a in LAW_LEVELS else b["cap"]) + len(starts) - 1
                res = search(space, evaluate, budget=n, batch=b["batch"], seed=seed,
                             start=starts, fixed=fixed, anchors=b.get("walkers", 8))
                searched_n, rounds, refined = len(res.tried), 0, 0
                # far moves from ten points where a point's cost little: far moves of regime
                # d's ten stored MPC points beat its frontier by 26 % (training seeds), where
                # six certificate rounds from three had not closed the gap
                reach = b.get("reach_small", b.get("reach", 0)) if len(
                    space) <= COORDINATE_KNOBS else b.get("reach", 0)
                def certificate(round_: int, res=res, evaluate=evaluate, reach=reach):
                    return certify(res, evaluate, proposals=b["proposals"],
                                   anchors=b["anchors"], joint=b.get("joint", 0),
                                   reach=reach, seed=seed + round_)

                while True:  # certificate rounds: a beaten frontier absorbs its challengers
                    cert = certificate(rounds)
                    rounds += 1
                    if cert.converged or rounds >= b["rounds"]:
                        break
                    res.absorb(cert.challengers)
                    # and is polished where it was beaten, from the challengers that beat it
                    refined += polish(res, evaluate, budget=b.get("refine", 0),
                                      starts=[c for c, _ in cert.beaten],
                                      anchors=b.get("walkers", 6), batch=b["batch"],
                                      seed=seed + 100 + rounds)
                if not cert.converged:  # the last round's challengers are evaluations too:
                    res.absorb(cert.challengers)  # what beat the frontier joins it
                attacks: list[float] = []
                done = result["regimes"].get(r, {})
                others = {k: [p["tuning"] for p in (done.get(k) or plan.stored_search(r, k)
                                                    or {}).get("points", [])]
                          for k in ATTACKED if k != a}
                # the hand tuner's moves, as `study challenge` makes them
                moves = {"hand": plan.HAND.get(a, []), "default": arch.default_point,
                         "extra": lambda front, a=a, others=others: grid(a, front, others)}
                for i in range(b.get("attack", 0) if a in ATTACKED else 0):
                    margin, refined_i = _attack(
                        res, evaluate, refine=b.get("refine", 0), walkers=b.get("walkers", 6),
                        batch=b["batch"], seed=seed + 200 + i, **moves)
                    attacks.append(margin)
                    refined += refined_i
                    say(f"regime {r}, {a}: attack {i + 1} beats the frontier by "
                        f"{100 * margin:+.2f} %")
                    if not margin > ATTACK_TOL:
                        break
                if attacks:  # the certificate again, on the frontier the attacks left
                    cert = certificate(rounds)
                    rounds += 1
                    if not cert.converged:
                        res.absorb(cert.challengers)
                val = validate(res.front, lambda ts, scen=scen, kind=arch.kind: ev(
                    scen, dict(sets or {}), ts, VALIDATION_SEEDS, kind))
                held: list[float] = []
                held_n = 0
                if attacks:  # and on the seeds the stored points are chosen on, both sets
                    val, held, held_n = attack_stored(
                        val, res.knobs, lambda ts, scen=scen, kind=arch.kind: ev(
                            scen, dict(sets or {}), ts, TRAIN_SEEDS + VALIDATION_SEEDS, kind),
                        rounds=b["attack"], seed=seed + 300, **moves,
                        progress=functools.partial(_say_as, say,
                                                   f"regime {r}, {a}: stored points' attack"))
                rec = _record(res, cert, ev.failures[f0:], searched_n, rounds, val, refined,
                              reach, attacks, held, held_n)
                result["regimes"].setdefault(r, {})[a] = rec
                # written as it goes: an interrupted search keeps what it finished
                write_tunings(path, result)
                say(f"regime {r}, {a}: {len(res.tried)} evaluations, "
                    f"{len(res.front)} on the frontier, "
                    f"{'converged' if rec['converged'] else 'not converged'} "
                    f"({time.perf_counter() - t0:.0f} s)")
            # per regime: its searches' wall time here and the CPU of their runs, one entry
            # per search (a later one of the same or more architectures replaces it)
            was = times.get(r) or []
            times[r] = [e for e in (was if isinstance(was, list) else [was])
                        if not set(e["archs"]) <= set(archs)] + [
                {"archs": list(archs), "wall_s": round(time.perf_counter() - t_r, 1),
                 "cpu_s": round(ev.cpu_s - cpu_r, 1)}]
            write_tunings(path, result)
    finally:
        ev.close()
    result["meta"]["cpu_s"] = round(ev.cpu_s, 1)
    result["meta"]["wall_s"] = round(time.perf_counter() - t0, 1)
    write_tunings(path, result)
    return result


#: The margin (relative, in both error and effort) an attack must beat the frontier by to
#: count: the study's own 2 %.
ATTACK_TOL = 0.02


def _attack(res: SearchResult, evaluate, *, refine: int, walkers: int, batch: int,
            seed: int, **attack) -> tuple[float, int]:
    """One round of the hand tuner's attack (:func:`studies.paper.challenge.challenge_front`
    with ``attack``'s hand tunings, grid and default) on the frontier ``res`` would store
    (its :func:`studies.paper.search.simplify` at :data:`STORE_TOL`, at most :data:`KEEP`
    points): every tuning it evaluated joins the search (what the search evaluated is not
    run again); when its best beats that frontier by more than :data:`ATTACK_TOL`, the
    search is polished from its (at most four) best of those that beat it by that much
    (``refine`` evaluations at most). Returns the best margin and the polish's
    evaluations."""
    stored, _ = simplify(res.front, STORE_TOL, KEEP)
    found: list[Tried] = []
    got = challenge_front([p.overrides for p in stored], res.knobs, evaluate, seed=seed,
                          tried=found, known={_key(t.overrides): t for t in res.tried},
                          **attack)
    for t in found:
        t.origin = "attack"
    res.absorb(found)
    margin = _best(got)
    if not margin > ATTACK_TOL:
        return margin, 0
    scored = [(both_margin(t, stored), i) for i, t in enumerate(found)]
    tops = [found[i] for m, i in sorted(scored, reverse=True)[:4] if m > math.log1p(ATTACK_TOL)]
    return margin, polish(res, evaluate, budget=refine, starts=tops, anchors=walkers,
                          batch=batch, seed=seed)


def attack_stored(val: dict, knobs_: Sequence[Knob], evaluate, *, rounds: int, seed: int = 0,
                  progress: Callable[[str], None] | None = None, **attack
                  ) -> tuple[dict, list[float], int]:
    """The stored frontier (:func:`validate`'s ``val``) attacked on the seeds its points
    are chosen on, training and validation (``evaluate`` runs both; a tuning that loses
    control on one fails): at most ``rounds`` rounds of the hand tuner's attack
    (:func:`studies.paper.challenge.challenge_front` with ``attack``'s hand tunings, grid
    and default); after a round that beats it by more than :data:`ATTACK_TOL`, the stored
    points are chosen again (:func:`studies.paper.search.simplify` at :data:`STORE_TOL`, at
    most :data:`KEEP`) from the Pareto front of the points and the attack's tunings, and
    the next round attacks them; where :data:`KEEP` points no longer pass within
    :data:`STORE_TOL` (or the validation's deviation) of that front, the points stay and
    the rounds end. Why: the search's frontier is chosen on four training
    seeds and its attack there (:func:`_attack`) fits their noise; the study's attack on
    twelve seeds beat a hybrid frontier its training attack passed by 3.7 %. Returns
    ``val`` with the new points (and ``deviation``; its ``candidates`` and ``lost`` are
    still those of the validation), each round's best margin and the evaluations run (a
    tuning an earlier round ran is not run again)."""
    say = progress or (lambda text: None)
    margins: list[float] = []
    train, val_seeds = set(TRAIN_SEEDS), set(VALIDATION_SEEDS)
    pts0 = val["points"]
    known = {_key(t.overrides): t for t, _, _ in pts0}
    for i in range(rounds):
        pts = [t for t, _, _ in val["points"]]
        found: list[Tried] = []
        got = challenge_front([p.overrides for p in pts], knobs_, evaluate, seed=seed + i,
                              tried=found, known=known, **attack)
        for t in found:
            t.origin = "attack"
            known[_key(t.overrides)] = t
        margin = _best(got)
        margins.append(margin)
        say(f"{i + 1}: best margin {100 * margin:+.2f} %")
        if not margin > ATTACK_TOL:
            break
        pool = {_key(t.overrides): t for t in [*pts, *(f for f in found if f.ok)]}
        kept, dev = simplify(pareto_front(list(pool.values())), STORE_TOL, KEEP)
        if dev > max(STORE_TOL, val["deviation"]):
            # KEEP points no longer pass within STORE_TOL of the front they are chosen
            # from: the curve would have gaps for the next round to beat (b's hybrid's
            # margins grew from 2 % to 14 % over six rounds). The points stay; the round's
            # margin stands.
            say(f"{i + 1}: its front needs more than {KEEP} points; the points stay")
            break
        val = {**val, "points": [(t, _seeds(t, train), _seeds(t, val_seeds)) for t in kept],
               "deviation": dev}
    return val, margins, len(known) - len(pts0)


def _best(got: dict) -> float:
    """A challenge's best margin (-inf where nothing ran without failing)."""
    return got["best_margin"] if got["best_margin"] is not None else -math.inf


def _say_as(say: Callable[[str], None], prefix: str, text: str) -> None:
    say(f"{prefix} {text}")


def _seeds(t: Tried, seeds: set[int]) -> Tried:
    """``t`` on ``seeds`` only."""
    return Tried(t.overrides, {s: v for s, v in (t.by_seed or {}).items() if s in seeds},
                 t.origin)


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


def anchors(regime: str, key: str, start: dict, space: Sequence[Knob], done: dict
            ) -> list[dict]:
    """Further first tunings of ``key``'s search in ``regime`` beside the scenario's own
    (``start``): the hybrid from every stored point of the MPC's frontier, each under the
    scenario's guard and under the widest guard (``eps`` at its top: the MPC nearly alone;
    from four of them, regime g's hybrid frontier lay 2.3 % above a hand tuning of that kind
    between them), and from three of the tube's; a switching law from four of the hybrid's
    frontier. So the hybrid's search starts where the controllers it switches between
    already are, and can only improve on them. The frontiers are this tune's (``done``: the
    regime's records so far) or else the stored ones."""
    keys = {k.key for k in space}

    def front_of(k: str, most: int) -> list[dict]:
        rec = done.get(k) or plan.stored_search(regime, k)
        pts = [Tried(p["tuning"], None) for p in (rec or {}).get("points", [])]
        return [{q: v for q, v in p.overrides.items() if q in keys} for p in thin(pts, most)]

    out: list[dict] = []
    if key == "hybrid":
        eps = next((k for k in space if k.key == "controller.hybrid.eps"), None)
        for t in front_of("mpc", KEEP):
            out.append({**start, **t})
            if eps is not None:
                out.append({**start, **t, eps.key: eps.high})
        out += [{**start, **t} for t in front_of("tube", 3)]
    elif key in LAW_LEVELS:
        out += [{**start, **t} for t in front_of("hybrid", 4)]
    seen, unique = [start], []
    for o in out:
        if o not in seen:
            seen.append(o)
            unique.append(o)
    return unique


def validate(front: Sequence[Tried], evaluate, tol: float = STORE_TOL, keep: int = KEEP
             ) -> dict:
    """The stored frontier: the candidates of ``front`` (:func:`simplify` at ``tol / 2``,
    at most ``3 keep``) re-run by ``evaluate`` on the validation seeds; a candidate that
    fails or loses control there is dropped, the rest are judged on both seed sets' means
    (:func:`pareto_front`) and the fewest points within ``tol`` of them are kept (at most
    ``keep``). Returns ``points`` (Tried, their ``by_seed`` both sets'), ``candidates``,
    ``lost`` (the dropped tunings) and ``deviation`` (the largest margin, in log units, of
    a validated frontier point left out)."""
    cands, _ = simplify(front, tol / 2, 3 * keep)
    got = evaluate([c.overrides for c in cands]) if cands else []
    both, lost = [], []
    for c, g in zip(cands, got, strict=True):
        v = Tried(c.overrides, g, "validation")
        if v.ok:
            both.append((Tried(c.overrides, {**(c.by_seed or {}), **(g or {})}, c.origin),
                         c, v))
        else:
            lost.append(c.overrides)
    front_both = pareto_front([t for t, _, _ in both])
    pts, dev = simplify(front_both, tol, keep)
    by = {id(t): (c, v) for t, c, v in both}
    return {"points": [(t, *by[id(t)]) for t in pts], "candidates": len(cands), "lost": lost,
            "deviation": dev}


def _record(res: SearchResult, cert, failures: list[dict], searched: int, rounds: int,
            val: dict, refined: int = 0, reach: int = 0, attacks: Sequence[float] = (),
            held: Sequence[float] = (), held_n: int = 0) -> dict:
    """What is stored of one search (``searched``: its evaluations before the certificate
    rounds; ``rounds``: how many certificates were tried, the last one's outcome stored;
    ``val``: :func:`validate`'s outcome; ``refined``: the polish's evaluations between
    certificate rounds and attack rounds; ``reach``: the frontier points each round moved far,
    ``certificate_reach``, 0 in records stored before the far moves). A point's ``x`` and
    ``y`` are its means on the training seeds, ``x_val`` and ``y_val`` on the validation
    seeds. A certificate that failed its last round had its challengers absorbed
    (``beaten``: those that beat the frontier before, now on it); a converged one's are
    not part of the result. ``attacks``: the best margin of each attack round on the
    training seeds (none for an architecture not attacked), ``held``: of each round on
    the stored points (:func:`attack_stored`, ``held_n`` evaluations on both seed sets);
    the search counts as converged when its certificate held (``certified``) and the last
    attack round did not beat the frontier by more than :data:`ATTACK_TOL`."""
    extra = [] if not cert.converged else cert.challengers
    last = [*attacks, *held]
    converged = cert.converged and not (last and last[-1] > ATTACK_TOL)
    return {"evaluations": len(res.tried) + len(extra),
            "search_evaluations": searched, "certificate_rounds": rounds,
            "certificate_reach": reach,
            "refine_evaluations": refined,
            "failed": len(res.failed) + sum(not c.ok for c in extra),
            "failures": [{"tuning": f["tuning"], "seed": f["seed"], "error": f["error"]}
                         for f in failures][:20],
            "ref": list(res.ref), "hypervolume": [list(h) for h in res.history],
            "converged": converged, "certified": cert.converged,
            "challengers": len(cert.challengers),
            "attack_margins": [round(m, 6) for m in attacks],
            "stored_attack_margins": [round(m, 6) for m in held],
            "stored_attack_evaluations": held_n,
            "beaten": [{"tuning": c.overrides, "x": c.x, "y": c.y, "beat": f.overrides}
                       for c, f in cert.beaten],
            "front_size": len(res.front),
            "validation": {"candidates": val["candidates"], "lost": len(val["lost"]),
                           "lost_tunings": val["lost"][:10],
                           "deviation": round(val["deviation"], 6)},
            "points": [{"tuning": c.overrides, "x": c.x, "y": c.y, "x_val": v.x, "y_val": v.y}
                       for _, c, v in val["points"]]}


def write_tunings(path: Path, tunings: dict) -> None:
    """``tunings`` as TOML (written atomically)."""
    import tomli_w

    tmp = path.with_suffix(".toml.tmp")
    tmp.write_text("# hycosim study tune: frontiers found by search (see studies/paper/tune.py)"
                   "\n" + tomli_w.dumps(tunings), encoding="utf-8")
    os.replace(tmp, path)
