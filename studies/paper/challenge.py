"""``hycosim study challenge``: a hand tuner's attack on a stored frontier, on the study's
own seeds.

The study's convergence table checks each frontier against a fixed list of hand tunings
(:data:`studies.paper.plan.HAND`) and one joint move around each point. A reviewer with
more freedom tunes in every direction; this is that reviewer, made repeatable. Against one
(regime, architecture)'s stored frontier, evaluated on :data:`studies.paper.plan.SEEDS`
(which the search never ran), it tries

1. the study's hand tunings;
2. every knob of every frontier point moved far, alone (to its range's ends and a decade
   away: :func:`studies.paper.search.reach_moves`), and by 1.5 (``local_moves``); a
   random joint move around each point; for the MPC the decade grid of its two weights
   apart (``q_angle`` against ``q_rate``) and of its horizons; for the hybrid its guard's
   ``eps`` over the range on every point and the MPC's frontier under the widest guard;
3. a hill climb: single and joint moves of shrinking steps from the best four so far.

Each tuning is judged as the study judges a hand tuning: how far it lies below the
frontier in both error and effort at once (:func:`studies.paper.search.both_margin`;
``beats_both`` with 2 % is a margin over 2 %). The answer is the best margin and its
tuning, with every evaluation, written as JSON.

A climb on the study's seeds selects on those seeds: part of what it gains is their
noise (the frontier was chosen on others). So the best tunings found, and the frontier,
are run again on :data:`CONFIRM_SEEDS`, which neither the search nor the climb saw; their
margin there (``confirmed``) is what a tuning really gains.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from hycosim.automaton.exceptions import ParameterError

from . import plan
from .evaluator import Evaluator
from .search import (
    Tried,
    _key,
    beats_both,
    both_margin,
    joint_moves,
    local_moves,
    reach_moves,
)

__all__ = ["CLIMB", "CONFIRM", "CONFIRM_SEEDS", "STORED", "challenge", "challenge_front",
           "frontier_key", "grid", "stored_challenges"]

#: Seeds that neither the search (training and validation seeds), the study nor the
#: climb ran: the best tunings found are confirmed on them.
CONFIRM_SEEDS = tuple(range(301, 313))
#: How many of the best tunings are confirmed.
CONFIRM = 4
#: The challenges the study reports (``challenge_<regime>_<arch>.json``, as
#: :func:`challenge` writes them), each shown only while the frontier it attacked is the
#: stored one (:func:`frontier_key`).
STORED = Path(__file__).with_name("challenges")
#: The hill climb's step per round (a knob moved by this factor, or the share of a linear
#: knob's range :func:`studies.paper.search.moved` takes for it).
CLIMB = (1.5, 1.25, 1.1, 1.05)


def frontier_key(tunings: Sequence[dict]) -> str:
    """A short digest of a frontier's tunings (in any order): a stored challenge holds the
    key of the frontier it attacked, so a frontier searched anew shows none."""
    text = json.dumps(sorted(json.dumps(t, sort_keys=True) for t in tunings))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def stored_challenges(folder: Path = STORED) -> list[dict]:
    """The challenges in ``folder`` (regime, arch, the margins, how many tunings), each
    with ``current``: whether it attacked the frontier stored now."""
    out = []
    for f in sorted(folder.glob("challenge_*.json")) if folder.is_dir() else []:
        c = json.loads(f.read_text(encoding="utf-8"))
        rec = plan.stored_search(c["regime"], c["arch"])
        now = frontier_key([p["tuning"] for p in rec["points"]]) if rec else None
        out.append({k: c.get(k) for k in (
            "regime", "arch", "evaluated", "beating", "best_margin", "confirmed_margin",
            "wall_s", "cpu_s")} | {"best": plan.tuning_label(c["best"]["tuning"])
                                   if c.get("best") else None,
                                   "current": now == c.get("frontier_key")})
    return out


def grid(key: str, front: Sequence[Tried], others: dict[str, list[dict]]) -> list[dict]:
    """The architecture's own hand grid around ``front``: for the MPC its two weights apart
    by decades and its horizons; for the hybrid the guard's ``eps`` over its range on every
    frontier point, the guard off hysteresis and dwell, and the MPC's frontier
    (``others["mpc"]``) under the widest guard. Other architectures: none (the far, local
    and joint moves cover them)."""
    out: list[dict] = []
    if key == "mpc":
        m = "controller.mpc."
        out += [{m + "q_angle": q, m + "q_rate": r}
                for q in (30.0, 100.0, 300.0, 1e3, 3e3, 1e4, 3e4, 1e5)
                for r in (0.01, 0.1, 1.0, 10.0, 100.0, 1000.0)]
        out += [{m + "q_angle": 1e3, m + "q_rate": 10.0, m + "Np": n, m + "Nc": c}
                for n in (10, 20, 40, 60) for c in (1, 3, 5, 10)]
    elif key == "hybrid":
        h = "controller.hybrid."
        eps = next(k for k in plan.knobs(key) if k.key == h + "eps")
        levels = np.geomspace(eps.low, eps.high, 5).tolist()  # half-decades over its range
        for p in front:
            out += [{**p.overrides, h + "eps": e} for e in levels]
            out.append({**p.overrides, h + "hysteresis": 0.0, h + "dwell": 0.0})
        if front:
            out += [{**front[0].overrides, **t, h + "eps": eps.high}
                    for t in others.get("mpc", [])]
    return out


def challenge_front(front_tunings: Sequence[dict], knobs, evaluate: Callable, *,
                    hand: Sequence[dict] = (), extra: Callable[[list[Tried]], list[dict]]
                    = lambda front: [], rounds: int = len(CLIMB), tol: float = 0.02,
                    default: dict | None = None, seed: int = 0,
                    confirm: Callable | None = None, progress: Callable[[str], None] | None
                    = None, tried: list[Tried] | None = None,
                    known: dict[tuple, Tried] | None = None) -> dict:
    """Attack the frontier of ``front_tunings`` (see the module's text for the moves).

    ``evaluate(tunings)`` returns per tuning ``{seed: (effort, error)}`` or None (failed),
    as :func:`studies.paper.search.search`'s does; ``default`` is laid under every tuning
    (the architecture's fixed point), ``extra(front)`` adds the architecture's own grid
    (:func:`grid`). Each tuning is evaluated once. Returns ``best_margin`` (relative:
    ``e^m - 1`` of :func:`studies.paper.search.both_margin`), ``best`` (its tuning, effort
    and error), ``beating`` (how many beat the frontier by more than ``tol`` in both),
    ``evaluated``, ``failed`` and per stage its best margin (``stages``). With
    ``confirm`` (an ``evaluate`` on other seeds), the :data:`CONFIRM` best tunings and the
    frontier are run again by it: ``confirmed`` holds each one's margin on both seed sets,
    ``confirmed_margin`` the best on the other seeds. ``tried``, when given, is extended
    with every tuning the attack evaluated (a search absorbs them: ``study tune``'s last
    certificate is this attack); ``known`` maps tunings (:func:`studies.paper.search._key`
    of the tuning with ``default`` under it) already evaluated on the same seeds to their
    :class:`~studies.paper.search.Tried`, which are not run again.
    """
    if not isinstance(rounds, int) or isinstance(rounds, bool) or not 0 <= rounds <= len(CLIMB):
        raise ParameterError(f"`rounds` must be an int in [0, {len(CLIMB)}]; got {rounds!r}.")
    say = progress or (lambda text: None)
    base = dict(default or {})
    seen: dict[tuple, Tried] = {}
    ran: list[Tried] = []  # what this attack evaluated (not ``known``)
    known = known or {}

    def run(tunings: Sequence[dict]) -> list[Tried]:
        full = [{**base, **t} for t in tunings]
        for t in full:
            if _key(t) in known:
                seen.setdefault(_key(t), known[_key(t)])
        new = list({_key(t): t for t in full if _key(t) not in seen}.values())
        if new:
            for t, got in zip(new, evaluate(new), strict=True):
                seen[_key(t)] = Tried(t, got, "hand")
                ran.append(seen[_key(t)])
        return [seen[_key(t)] for t in full]

    front = run(list(front_tunings))
    lost = [f.overrides for f in front if not f.ok]
    if lost:
        raise ParameterError(f"a frontier point fails on the challenge's seeds, so there is no "
                             f"frontier to attack; got {lost[0]}.")
    in_front = {_key(f.overrides) for f in front}

    def candidates(among) -> list[Tried]:
        """The tunings of ``among`` that ran without failing and are no frontier point."""
        return [h for h in among if h.ok and _key(h.overrides) not in in_front]

    def score(h: Tried) -> float:
        return math.expm1(both_margin(h, front)) if h.ok else -math.inf

    stages: list[dict] = []

    def stage(name: str, got: list[Tried]) -> None:
        best = max(candidates(got), key=score, default=None)
        stages.append({"stage": name, "tunings": len(got),
                       "best_margin": None if best is None else score(best)})
        say(f"{name}: {len(got)} tunings, best margin "
            + ("-" if best is None else f"{100 * score(best):+.2f} %"))

    stage("hand", run(list(hand)))
    moves = (reach_moves(front, knobs) + local_moves(front, knobs, CLIMB[0])
             + joint_moves(front, knobs, 1.3, seed=seed) + extra(front))
    stage("far, local, joint and grid moves", run(moves))
    for i, f in enumerate(CLIMB[:rounds]):
        tops = sorted(candidates(seen.values()), key=score, reverse=True)[:4]
        got = run(local_moves(tops[:2], knobs, f)
                  + joint_moves([t for t in tops for _ in range(2)], knobs, f, seed=seed + i))
        stage(f"climb {i + 1} (step {f})", got)
    found = candidates(seen.values())
    if tried is not None:
        tried.extend(ran)
    best = max(found, key=score, default=None)
    confirmed: list[dict] = []
    if confirm is not None and found:
        tops = sorted(found, key=score, reverse=True)[:CONFIRM]
        got = confirm([f.overrides for f in front] + [t.overrides for t in tops])
        again = [Tried(t.overrides, g, "confirm") for t, g in
                 zip([*front, *tops], got, strict=True)]
        front2, tops2 = again[:len(front)], again[len(front):]
        if all(f.ok for f in front2):
            confirmed = [{"tuning": t.overrides, "margin": score(t),
                          "confirmed_margin": math.expm1(both_margin(t2, front2))
                          if t2.ok else None}
                         for t, t2 in zip(tops, tops2, strict=True)]
            say("confirmed on other seeds: "
                + ", ".join("-" if c["confirmed_margin"] is None else
                            f"{100 * c['margin']:+.2f} % -> {100 * c['confirmed_margin']:+.2f} %"
                            for c in confirmed))
    return {"front": [{"tuning": f.overrides, "x": f.x, "y": f.y} for f in front],
            "confirmed": confirmed,
            "confirmed_margin": max((c["confirmed_margin"] for c in confirmed
                                     if c["confirmed_margin"] is not None), default=None),
            "best_margin": None if best is None else score(best),
            "best": None if best is None else {"tuning": best.overrides, "x": best.x,
                                               "y": best.y},
            "beating": sum(beats_both(h, front, tol) for h in found),
            "evaluated": len(seen), "failed": sum(not h.ok for h in seen.values()),
            "stages": stages}


def challenge(out: Path, regime: str, key: str, *, tunings: Path | None = None,
              rounds: int = len(CLIMB), workers: int | None = None,
              progress: Callable[[str], None] | None = None) -> dict:
    """Attack ``key``'s stored frontier in ``regime`` (from ``tunings``, default the
    study's own file) on the study's seeds; write ``out/challenge_<regime>_<key>.json``
    and return what :func:`challenge_front` found, with the seeds, the time and the CPU
    of the runs."""
    if regime not in plan.REGIMES:
        raise ParameterError(f"`regime` must be one of {sorted(plan.REGIMES)}; got {regime!r}.")
    if key not in plan.searched():
        raise ParameterError(f"`arch` must be one of {plan.searched()}; got {key!r}.")
    path = tunings or plan.STORED
    recs = plan.load_tunings(path).get("regimes", {}).get(regime, {})
    if key not in recs:
        raise ParameterError(f"{path} stores no search of {key!r} in regime {regime!r}; got "
                             f"the architectures {sorted(recs)}.")
    a, scen = plan.arch(key), plan.REGIMES[regime][0]
    others = {k: [p["tuning"] for p in r.get("points", [])] for k, r in recs.items()}
    ev = Evaluator(workers)
    t0 = time.perf_counter()
    try:
        res = challenge_front(
            others[key], plan.knobs(key), lambda ts: ev(scen, {}, ts, plan.SEEDS, a.kind),
            hand=plan.HAND.get(key, []), extra=lambda front: grid(key, front, others),
            rounds=rounds, default=a.default_point, progress=progress,
            confirm=lambda ts: ev(scen, {}, ts, CONFIRM_SEEDS, a.kind))
    finally:
        ev.close()
    res.update({"regime": regime, "scenario": scen, "arch": key, "tunings": path.name,
                "frontier_key": frontier_key(others[key]),
                "seeds": list(plan.SEEDS), "confirm_seeds": list(CONFIRM_SEEDS),
                "wall_s": round(time.perf_counter() - t0, 1), "cpu_s": round(ev.cpu_s, 1)})
    out.mkdir(parents=True, exist_ok=True)
    (out / f"challenge_{regime}_{key}.json").write_text(json.dumps(res, indent=1),
                                                        encoding="utf-8")
    return res
