"""Frontiers by search: a multi-objective search over an architecture's knobs, and the test
that certifies its frontier converged.

An architecture's frontier of tracking error against effort is not a hand grid but the
outcome of a search over every knob it has (its registry entry's search space, a tuple of
:class:`studies.controllers.Knob`), by optuna's multi-objective
TPE sampler, on *training* seeds; each evaluation runs one tuning on all of them (paired:
seed s is the same noise realisation whatever the tuning). The search stops after its
budget; its convergence is shown two ways:

* the hypervolume of the training frontier against evaluations (:func:`hypervolume`,
  exact in two objectives), recorded after every batch;
* the certificate (:func:`certify`): a further round of tunings - the sampler's next
  proposals and local perturbations of every frontier point, each knob moved apart - is
  evaluated, and the frontier counts as *converged* when none of them beats it
  (:func:`beats`: lower error by more than ``tol`` at no more than ``1 + tol`` times the
  effort of the frontier point it is set against, the paired 95 % interval of the error
  difference below 0).

Everything here is generic: an evaluation is a function from a batch of tunings (scenario
overrides) to, per tuning, a mapping seed -> (effort, error), or None for a failed run.
:mod:`studies.paper.tune` puts the study's architectures and regimes on it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from hycosim.automaton.exceptions import ParameterError

from .stats import _ci

if TYPE_CHECKING:  # a knob is the registry's (studies.controllers.Knob); any alike will do
    from hycosim.studies.controllers import Knob

__all__ = ["Certificate", "SearchResult", "Tried", "beats", "beats_both", "both_margin",
           "certify", "distribution", "hypervolume", "joint_moves", "local_moves", "margin",
           "midpoint", "reach_moves",
           "moved", "pareto_front", "polish", "search", "simplify", "thin"]

#: An evaluation: tunings -> per tuning {seed: (effort, error)}, or None where it failed.
Evaluate = Callable[[list[dict]], list["dict[int, tuple[float, float]] | None"]]


def distribution(knob: Knob):
    """The optuna distribution of a knob."""
    from optuna.distributions import (
        CategoricalDistribution,
        FloatDistribution,
        IntDistribution,
    )

    if knob.choices:
        return CategoricalDistribution(list(knob.choices))
    if knob.integer:
        return IntDistribution(int(knob.low), int(knob.high), log=knob.log)
    return FloatDistribution(knob.low, knob.high, log=knob.log)


def moved(knob: Knob, value, factor: float, up: bool):
    """``value`` of ``knob`` moved one step of ``factor`` up or down, clipped to the range:
    times or over ``factor`` on a log knob, a quarter of the range times ``factor - 1`` on
    a linear one (1.5: an eighth of the range); a categorical knob moves to its
    neighbouring choice."""
    if knob.choices:
        i = list(knob.choices).index(value) + (1 if up else -1)
        return knob.choices[min(max(i, 0), len(knob.choices) - 1)]
    if knob.log:
        v = value * factor if up else value / factor
    else:
        step = (knob.high - knob.low) * (factor - 1.0) / 4
        v = value + step if up else value - step
    v = min(max(v, knob.low), knob.high)
    return int(round(v)) if knob.integer else float(v)


@dataclass
class Tried:
    """One evaluated tuning: its overrides, per seed (effort, error), and the means ``x``
    (effort) and ``y`` (error), infinite for a failed evaluation (``ok`` False)."""

    overrides: dict
    by_seed: dict[int, tuple[float, float]] | None
    origin: str = "search"
    ok: bool = field(init=False)
    x: float = field(init=False)
    y: float = field(init=False)

    def __post_init__(self):
        v = np.array(list((self.by_seed or {}).values()), dtype=float).reshape(-1, 2)
        self.ok = len(v) > 0 and bool(np.isfinite(v).all())
        self.x, self.y = (float(m) for m in v.mean(axis=0)) if self.ok else (math.inf, math.inf)


def pareto_front(tried: Sequence[Tried]) -> list[Tried]:
    """The tunings no other beats in both means (effort, error), by effort; failed ones
    never count."""
    ok = [t for t in tried if t.ok]
    front = [p for p in ok if not any(q.x <= p.x and q.y <= p.y and (q.x < p.x or q.y < p.y)
                                      for q in ok)]
    # equal means (a knob with no effect): keep the first
    seen, out = set(), []
    for p in sorted(front, key=lambda p: (p.x, p.y)):
        if (p.x, p.y) not in seen:
            seen.add((p.x, p.y))
            out.append(p)
    return out


def hypervolume(points: Sequence[tuple[float, float]], ref: tuple[float, float]) -> float:
    """The area dominated by ``points`` (both objectives minimised) and bounded by ``ref``:
    exact, by sweeping the non-dominated points in order of the first objective."""
    pts = sorted((x, y) for x, y in points if x < ref[0] and y < ref[1])
    area, y_prev = 0.0, ref[1]
    for x, y in pts:
        if y < y_prev:
            area += (ref[0] - x) * (y_prev - y)
            y_prev = y
    return area


def _attained(x: float, front: Sequence[Tried]) -> tuple[list[tuple[Tried, float]], str]:
    """The frontier's error at effort ``x`` as weights on its points: between two adjacent
    points along the power law through them (linear in log effort and log error, see
    :func:`_level`), beyond its ends the end point.

    A frontier of finitely many tunings is a sample of a curve, and a new point in a gap
    between two of them on that curve is no improvement. Error against effort falls
    roughly as a power of it (error times effort is nearly constant along the MPC's
    frontiers), so the straight chord between two points lies above the curve: by 4 % in
    the middle of a gap of a factor 1.5 in effort on ``y ~ 1/x``, enough for a tuning on
    the curve to seem to beat the frontier by 2 % in both; the power law through the two
    points is exact there.
    """
    f = sorted(front, key=lambda p: p.x)
    if x <= f[0].x:
        return [(f[0], 1.0)], "cheaper"
    if x >= f[-1].x:
        return [(f[-1], 1.0)], "dearer"
    j = next(i for i in range(1, len(f)) if f[i].x >= x)
    a, b = f[j - 1], f[j]
    if not b.x > a.x:
        w = 0.0
    elif a.x > 0:
        w = math.log(x / a.x) / math.log(b.x / a.x)
    else:  # an effort of 0 has no logarithm: the chord
        w = (x - a.x) / (b.x - a.x)
    return [(a, 1.0 - w), (b, w)], "inside"


def _level(weights: Sequence[float], ys: Sequence[float]) -> float:
    """The interpolated error of weights ``weights`` on errors ``ys``: their weighted
    geometric mean (the power law of :func:`_attained`), or the arithmetic one where an
    error is not positive (no logarithm)."""
    if all(y > 0 for y in ys):
        return math.exp(sum(w * math.log(y) for w, y in zip(weights, ys, strict=True)))
    return sum(w * y for w, y in zip(weights, ys, strict=True))


def beats(q: Tried, front: Sequence[Tried], tol: float = 0.02) -> Tried | None:
    """The frontier point that ``q`` beats (the nearest of the two it falls between), or
    None.

    q beats the frontier where it dominates it: its error is below the frontier's at q's
    effort by more than ``tol`` (relative; the frontier's error at an effort between two
    of its points is the power law through them, :func:`_attained`), with the paired 95 %
    interval of the difference (per seed, on the seeds all of them ran, the frontier's
    error interpolated seed by seed) below 0. A q cheaper than every
    frontier point beats it when its error is lower than the cheapest point's by that
    margin; a q dearer than every frontier point dominates none of them (it extends the
    frontier, which the hypervolume history shows, but beats no point of it).
    """
    if not q.ok or not front:
        return None
    parts, where = _attained(q.x, front)
    if where == "dearer":
        return None  # dearer than the whole frontier: it dominates none of its points
    ws = [w for _, w in parts]
    level = _level(ws, [p.y for p, _ in parts])
    if q.y >= level * (1 - tol):
        return None
    mine, theirs = q.by_seed or {}, [p.by_seed or {} for p, _ in parts]
    seeds = sorted(set(mine).intersection(*theirs))
    d = [mine[s][1] - _level(ws, [b[s][1] for b in theirs]) for s in seeds]
    nearest = max(parts, key=lambda pw: pw[1])[0]
    if len(d) > 1:
        return nearest if _ci(d)["high"] < 0 else None
    return nearest if d and d[0] < 0 else None


@dataclass
class SearchResult:
    """A search's evaluations (in order), its hypervolume history and reference point."""

    tried: list[Tried]
    history: list[tuple[int, float]]
    ref: tuple[float, float]
    knobs: tuple[Knob, ...] = ()
    fixed: dict = field(default_factory=dict)
    #: the optuna study, whose sampler proposes the certificate's challengers
    study: Any = None

    @property
    def front(self) -> list[Tried]:
        return pareto_front(self.tried)

    @property
    def failed(self) -> list[Tried]:
        return [t for t in self.tried if not t.ok]

    def absorb(self, challengers: Sequence[Tried]) -> None:
        """Make a certificate's challengers part of the search (a further round): they join
        the evaluations (so the frontier they improve is the one challenged next), the
        sampler hears of them, and the hypervolume history gets a point."""
        import optuna

        dists = {k.key: distribution(k) for k in self.knobs}
        for c in challengers:
            self.tried.append(c)
            if self.study is not None:
                try:
                    trial = optuna.trial.create_trial(
                        params={k: c.overrides[k] for k in dists}, distributions=dists,
                        values=[c.x, c.y] if c.ok else None,
                        state=optuna.trial.TrialState.COMPLETE if c.ok
                        else optuna.trial.TrialState.FAIL)
                except (KeyError, ValueError):  # a hand tuning outside the knobs' ranges,
                    continue  # or without one of them: an evaluation the sampler cannot hold
                self.study.add_trial(trial)
        self.history.append((len(self.tried), hypervolume([(p.x, p.y) for p in self.front],
                                                          self.ref)))


def _ref_point(tried: Sequence[Tried]) -> tuple[float, float]:
    """A fixed reference point: 10 % beyond the worst finite mean in each objective of the
    first batch (fixed for the whole search, so the history is monotone)."""
    ok = [t for t in tried if t.ok]
    if not ok:
        raise ParameterError("the search's first batch had no successful evaluation; "
                             "nothing to measure a hypervolume against")
    return (1.1 * max(t.x for t in ok), 1.1 * max(t.y for t in ok))


def search(knobs: Sequence[Knob], evaluate: Evaluate, *, budget: int, batch: int = 8,
           seed: int = 0, start: Sequence[dict] = (), fixed: dict | None = None,
           explore: float = 0.5, factor: float = 1.5, anchors: int = 8,
           on_batch: Callable[[SearchResult], None] | None = None) -> SearchResult:
    """Search ``knobs`` for the frontier of (effort, error), minimising both.

    Two phases: optuna's multi-objective TPE sampler explores the whole space for a share
    ``explore`` of the budget, then a polish refines the frontier it found
    (:func:`_polish`): a pattern search from each of at most ``anchors`` of its shape
    points on the frontier's tangent there, first moves by ``factor``, single knobs in a
    small space and random joint moves in a large one, the step shrinking where nothing
    improves. Every evaluation is told to the sampler, so its later proposals (the
    certificate's) know them all.

    Parameters
    ----------
    knobs : sequence of Knob
        The search space (at least one).
    evaluate : callable
        ``evaluate(tunings)`` -> per tuning ``{seed: (effort, error)}`` or None (failed).
    budget : int
        Evaluations in all, the ``start`` tunings included.
    batch : int
        Tunings asked for and evaluated together (one call of ``evaluate``).
    seed : int
        The sampler's seed (the search is reproducible for a deterministic ``evaluate``).
    start : sequence of dict
        Tunings evaluated first (e.g. the scenario's own and a former grid), so the search
        can only improve on them.
    fixed : dict, optional
        Overrides added to every tuning (not searched).
    explore : float
        The share of the budget the sampler explores before the polish, in (0, 1].
    factor : float
        The polish's first move (> 1).
    anchors : int
        Frontier points the polish moves from per round.
    on_batch : callable, optional
        Called with the result so far after every batch.
    """
    try:
        import optuna
    except ImportError:
        raise ParameterError("the frontier search needs optuna: pip install 'hycosim[tune]'"
                             ) from None
    if not knobs:
        raise ParameterError("`knobs` must name at least one knob; got none")
    if budget < 1 or batch < 1:
        raise ParameterError(f"`budget` and `batch` must be >= 1; got {budget}, {batch}")
    if not 0 < explore <= 1 or not factor > 1:
        raise ParameterError(f"`explore` must be in (0, 1] and `factor` > 1; got {explore}, "
                             f"{factor}")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    dists = {k.key: distribution(k) for k in knobs}
    sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True,
                                         n_startup_trials=max(2 * batch, 10))
    study = optuna.create_study(directions=["minimize", "minimize"], sampler=sampler)
    for s in start:
        study.enqueue_trial({k: v for k, v in s.items() if k in dists})
    fixed = dict(fixed or {})
    result = SearchResult([], [], (math.inf, math.inf), tuple(knobs), fixed, study)
    seen: set[tuple] = set()

    def run(tunings, trials=None, origin="search"):
        """Evaluate ``tunings`` and tell the sampler: the asked ``trials``, or (the
        polish's own tunings) as the evaluations :meth:`SearchResult.absorb` adds."""
        got = evaluate(tunings)
        new = [Tried(t, b, origin) for t, b in zip(tunings, got, strict=True)]
        seen.update(_key(t) for t in tunings)
        if trials is None:
            result.absorb(new)
        else:
            for trial, tried in zip(trials, new, strict=True):
                if trial.number < len(start):
                    tried.origin = "start"
                result.tried.append(tried)
                study.tell(trial, [tried.x, tried.y] if tried.ok else None,
                           state=optuna.trial.TrialState.COMPLETE if tried.ok
                           else optuna.trial.TrialState.FAIL)
            if not math.isfinite(result.ref[0]):
                result.ref = _ref_point(result.tried)
            result.history.append((len(result.tried), hypervolume(
                [(p.x, p.y) for p in result.front], result.ref)))
        if on_batch is not None:
            on_batch(result)
        return new

    n_explore = max(min(budget, len(start) + batch), round(explore * budget))
    while len(result.tried) < n_explore:
        trials = [study.ask(dists) for _ in range(min(batch, n_explore - len(result.tried)))]
        run([{**fixed, **t.params} for t in trials], trials)
    _polish(result, knobs, run, lambda: budget - len(result.tried), anchors, factor, batch,
            seed, seen)
    return result


#: The most knobs a polish still moves one at a time (beyond, random joint moves only:
#: in 13 dimensions a round of single moves of 8 points is 208 evaluations).
COORDINATE_KNOBS = 4
#: A polish walker stops below this step (a knob moved by 1 %: far below what moves
#: either objective by the 2 % that counts).
MIN_STEP = 1.01
#: Random joint moves per anchor and polish step (at least; a space of more knobs gets
#: as many as half its knobs).
JOINT_MOVES = 3


def _slope(front: Sequence[Tried], p: Tried) -> float:
    """The frontier's ``-d log(error) / d log(effort)`` at its point ``p``, from the
    neighbours on either side (0 at a flat end; 1 where nothing can be read)."""
    f = sorted(front, key=lambda q: q.x)
    i = next((j for j, q in enumerate(f) if q is p), None)
    if i is None or len(f) < 2:
        return 1.0
    a, b = f[max(i - 1, 0)], f[min(i + 1, len(f) - 1)]
    if not (a.x > 0 and b.x > a.x and a.y > 0 and b.y > 0):
        return 1.0
    return max(-(math.log(b.y) - math.log(a.y)) / (math.log(b.x) - math.log(a.x)), 0.0)


@dataclass
class _Walker:
    """One pattern search of the polish: where it is, the frontier's slope it keeps to
    (its objective :meth:`goal`) and its step."""

    point: Tried
    slope: float
    step: float

    def goal(self, q: Tried) -> float:
        """``log error + slope log effort``: lower is better across the frontier."""
        return math.log(max(q.y, 1e-300)) + self.slope * math.log(max(q.x, 1e-300))


def polish(result: SearchResult, evaluate: Evaluate, *, budget: int,
           starts: Sequence[Tried] = (), anchors: int = 6, factor: float = 1.3,
           batch: int = 8, seed: int = 0) -> int:
    """A further polish of a search's frontier (:func:`_polish`), ``budget`` evaluations
    at most, its first walkers from ``starts`` (e.g. the challengers that beat a
    certificate, once absorbed: where the frontier was weak) when given; the
    evaluations join the result (:meth:`SearchResult.absorb`). Returns how many ran."""
    if budget < 1:
        return 0
    seen = {_key(t.overrides) for t in result.tried}
    n0 = len(result.tried)

    def run(tunings, trials=None, origin="polish"):
        new = [Tried(t, b, origin) for t, b in
               zip(tunings, evaluate(tunings), strict=True)]
        seen.update(_key(t) for t in tunings)
        result.absorb(new)
        return new

    _polish(result, result.knobs, run, lambda: budget - (len(result.tried) - n0), anchors,
            factor, batch, seed, seen, starts=starts)
    return len(result.tried) - n0


def _polish(result: SearchResult, knobs: Sequence[Knob], run, left: Callable[[], int],
            anchors: int, factor: float, batch: int, seed: int, seen: set,
            starts: Sequence[Tried] = ()) -> None:
    """The polish: from at most ``anchors`` shape points of the frontier
    (:func:`simplify`), a pattern search each on the frontier's tangent there (minimise
    ``log error + s log effort``, ``s`` its slope, :func:`_slope`: the direction in which
    a move improves on the frontier rather than slides along it): every step tries the
    walker's single moves (at most :data:`COORDINATE_KNOBS` knobs) or random joint moves
    within its step, and the midpoints of neighbouring anchors (:func:`midpoint`, once per
    pass); a walker moves to its best try when that lowers its objective and halves its
    step in log (square root) when none does, and stops below :data:`MIN_STEP`. A pass
    ends when every walker has stopped, and the next starts from the frontier as it is
    then, until the budget is spent (or a pass tried nothing new). ``starts``: the first
    pass's walkers instead (those of them on the frontier)."""
    rng = np.random.default_rng(seed)
    first_starts = list(starts)
    while left() > 0:
        front = result.front
        on = [p for p in first_starts if any(p is q for q in front)][:anchors]
        first_starts = []
        base = sorted(on, key=lambda p: p.x) if on else simplify(front, 0.002, anchors)[0]
        walkers = [_Walker(p, _slope(front, p), factor) for p in base]
        first = [midpoint(a, b, knobs) for a, b in zip(base, base[1:], strict=False)]
        tried_any = False
        while walkers and left() > 0:
            asks: list[tuple[int, dict]] = [(-1, m) for m in first]
            first = []
            per = max(JOINT_MOVES, (len(knobs) + 1) // 2)
            for w, wk in enumerate(walkers):
                moves = local_moves([wk.point], knobs, wk.step) \
                    if len(knobs) <= COORDINATE_KNOBS else \
                    joint_moves([wk.point] * per, knobs, wk.step, seed=int(rng.integers(2**31)))
                asks += [(w, m) for m in moves]
            fresh, keys = [], set()
            for w, m in asks:
                k = _key(m)
                if k not in seen and k not in keys:
                    keys.add(k)
                    fresh.append((w, m))
            fresh = fresh[:left()]
            new: list[Tried] = []
            for i in range(0, len(fresh), batch):
                new += run([m for _, m in fresh[i:i + batch]], origin="polish")
            tried_any = tried_any or bool(new)
            for w, wk in enumerate(walkers):
                mine = [t for (v, _), t in zip(fresh, new, strict=False) if v == w and t.ok]
                best = min(mine, key=wk.goal, default=None)
                if best is not None and wk.goal(best) < wk.goal(wk.point) - 1e-9:
                    wk.point = best
                else:
                    wk.step = math.sqrt(wk.step)
            walkers = [wk for wk in walkers if wk.step > MIN_STEP]
        if not tried_any:
            return


def midpoint(a: Tried, b: Tried, knobs: Sequence[Knob]) -> dict:
    """The tuning halfway between ``a`` and ``b``: the geometric mean of a log knob, the
    mean of a linear one (rounded for an integer knob), ``a``'s choice of a categorical."""
    o = dict(a.overrides)
    for k in knobs:
        if k.key not in a.overrides or k.key not in b.overrides or k.choices:
            continue
        u, v = a.overrides[k.key], b.overrides[k.key]
        mid = math.sqrt(u * v) if k.log and u > 0 and v > 0 else 0.5 * (u + v)
        o[k.key] = int(round(mid)) if k.integer else float(mid)
    return o


def thin(front: Sequence[Tried], n: int) -> list[Tried]:
    """At most ``n`` points of a frontier, spread evenly along it by rank (both ends kept):
    the anchors a polish or a certificate moves from."""
    f = list(front)
    if len(f) <= n:
        return f
    return [f[round(i * (len(f) - 1) / (n - 1))] for i in range(n)] if n > 1 else f[:1]


def beats_both(q: Tried, front: Sequence[Tried], tol: float = 0.02) -> bool:
    """Whether ``q`` beats the frontier by more than ``tol`` in both effort and error
    (means): ``q`` made ``tol`` worse in both, ``(1 + tol) x, (1 + tol) y``, still lies
    below the frontier (its error at that effort, interpolated between its points as
    :func:`_attained` does; cheaper than all of them, its cheapest point's error). A q
    dearer than the whole frontier cannot beat it in effort."""
    if not q.ok or not front:
        return False
    parts, where = _attained(q.x * (1 + tol), front)
    if where == "dearer":
        return False
    return q.y * (1 + tol) < _level([w for _, w in parts], [p.y for p, _ in parts])


def margin(p: Tried, front: Sequence[Tried]) -> float:
    """How far ``p`` lies below the frontier ``front`` in both effort and error at once:
    the ``t`` with ``(x e^t, y e^t)`` on the frontier's curve (:func:`_attained`; beyond
    its ends, flat at the end point's error). Positive: ``p`` is better than the curve
    (made ``e^t`` times worse in both it would lie on it; :func:`beats_both` with
    ``tol`` is ``margin > log(1 + tol)`` within the curve's effort range); negative: the
    curve passes below it by that much."""
    if not p.ok or not front or not (p.x > 0 and p.y > 0):
        return -math.inf

    def gap(t: float) -> float:  # falls with t: the curve falls with effort
        parts, _ = _attained(p.x * math.exp(t), front)
        lv = _level([w for _, w in parts], [q.y for q, _ in parts])
        return (math.log(lv) if lv > 0 else -math.inf) - math.log(p.y) - t

    lo, hi = -1.0, 1.0
    while gap(lo) < 0 and lo > -64:
        lo *= 2
    while gap(hi) > 0 and hi < 64:
        hi *= 2
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gap(mid) > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def both_margin(p: Tried, front: Sequence[Tried]) -> float:
    """:func:`margin` as :func:`beats_both` counts it: no further than the frontier's
    dearest effort, beyond which the curve's flat extension is no frontier to beat in
    effort (a tuning dearer than all of it is better at most in error). ``beats_both(p,
    front, tol)`` holds where ``both_margin(p, front) > log(1 + tol)``."""
    if not p.ok or not front or not p.x > 0:
        return -math.inf
    return min(margin(p, front), math.log(max(q.x for q in front) / p.x))


def simplify(front: Sequence[Tried], tol: float = 0.01, most: int | None = None
             ) -> tuple[list[Tried], float]:
    """The fewest points of ``front`` (both ends kept) whose curve (:func:`_attained`)
    passes within ``tol`` of every other (:func:`margin` within ``+-log(1 + tol)``), at
    most ``most`` of them: ``(points by effort, the largest |margin| of a point left
    out)``. Points are added greedily, the farthest from the curve first, as a polyline
    is simplified; what is stored of a frontier of a hundred tunings, so that a tuning on
    its curve does not seem to beat the stored points in a gap between them."""
    f = sorted((p for p in front if p.ok), key=lambda p: (p.x, p.y))
    if len(f) <= 2 or (most is not None and most <= 2):
        keep = f if len(f) <= 2 else [f[0], f[-1]]
        rest = [p for p in f if p not in keep]
        return keep, max((abs(margin(p, keep)) for p in rest), default=0.0)
    chosen = {0, len(f) - 1}
    limit = math.log1p(tol)
    while True:
        kept = [f[i] for i in sorted(chosen)]
        devs = [(abs(margin(p, kept)), i) for i, p in enumerate(f) if i not in chosen]
        worst, i = max(devs, default=(0.0, -1))
        if worst <= limit or (most is not None and len(chosen) >= most):
            return kept, worst
        chosen.add(i)


def _key(tuning: dict) -> tuple:
    return tuple(sorted((k, repr(v)) for k, v in tuning.items()))


@dataclass
class Certificate:
    """The outcome of :func:`certify`: the challengers evaluated, those that beat the
    frontier (with the point each beat), and whether the frontier counts as converged."""

    challengers: list[Tried]
    beaten: list[tuple[Tried, Tried]]
    tol: float

    @property
    def converged(self) -> bool:
        return not self.beaten


def local_moves(front: Sequence[Tried], knobs: Sequence[Knob], factor: float = 1.5
                ) -> list[dict]:
    """Every frontier point with each knob moved one step up and one down, alone (the
    other knobs as they are): the tunings a hand tuner tries next."""
    out, seen = [], set()
    for p in front:
        for k in knobs:
            if k.key not in p.overrides:
                continue
            for up in (True, False):
                o = {**p.overrides, k.key: moved(k, p.overrides[k.key], factor, up)}
                key = _key(o)
                if o != p.overrides and key not in seen:
                    seen.add(key)
                    out.append(o)
    return out


def reach_moves(front: Sequence[Tried], knobs: Sequence[Knob], decade: float = 10.0
                ) -> list[dict]:
    """Every frontier point with each knob moved far, alone: to either end of its range
    and, on a log knob, a ``decade`` up and down (a categorical knob to its first and
    last choice). The moves a hand tuner makes before the fine ones, and the ones a
    search polished around its own points never tries: regime g's hybrid gained 9.7 %
    in both error and effort from its guard's ``eps`` at the range's end."""
    out, seen = [], set()
    for p in front:
        for k in knobs:
            if k.key not in p.overrides:
                continue
            v = p.overrides[k.key]
            far = [k.choices[0], k.choices[-1]] if k.choices else [k.low, k.high]
            if k.log and not k.choices:
                far += [moved(k, v, decade, True), moved(k, v, decade, False)]
            for w in far:
                if not k.choices:
                    w = int(round(w)) if k.integer else float(w)
                o = {**p.overrides, k.key: w}
                key = _key(o)
                if w != v and key not in seen:
                    seen.add(key)
                    out.append(o)
    return out


def joint_moves(front: Sequence[Tried], knobs: Sequence[Knob], factor: float = 1.3,
                seed: int = 0) -> list[dict]:
    """One tuning per frontier point with every knob moved at once by a random share of
    one step of ``factor`` (log-uniform in [1/factor, factor] on a log knob, likewise in
    steps on a linear one; a categorical knob keeps its value): the cheap check around
    each point, one evaluation each."""
    rng = np.random.default_rng(seed)
    out = []
    for p in front:
        o = dict(p.overrides)
        for k in knobs:
            if k.key not in o or k.choices:
                continue
            u = float(rng.uniform(-1.0, 1.0))
            f = factor ** abs(u)
            o[k.key] = moved(k, o[k.key], f, u > 0) if f > 1 else o[k.key]
        out.append(o)
    return out


def certify(result: SearchResult, evaluate: Evaluate, *, proposals: int = 8,
            factor: float = 1.5, tol: float = 0.02, anchors: int = 8, joint: int = 0,
            joint_factor: float = 1.3, seed: int = 0, reach: int = 0,
            front: Sequence[Tried] | None = None) -> Certificate:
    """Try to beat the frontier: ``proposals`` further tunings from the search's sampler
    (when the result has one), :func:`local_moves` by ``factor`` of ``anchors`` frontier
    points spread along it (:func:`thin`), :func:`reach_moves` (every knob to its range's
    ends and a decade away) of ``reach`` of them, and ``joint`` random joint moves within
    ``joint_factor`` (:func:`joint_moves`, seeded by ``seed``) of each of the frontier's
    shape points (:func:`simplify`, at most 12): the study's own check around its stored
    points, on the search's seeds. The frontier is converged when none beats it
    (:func:`beats` with ``tol``).

    ``front`` (default: the result's) is the frontier to challenge, e.g. the frontier
    re-evaluated on other seeds; ``evaluate`` then runs on those seeds too. Against the
    result's own frontier a move the search already evaluated is not run again (its runs
    are the same, and it is not on the frontier: it cannot beat it).
    """
    own = front is None
    front = list(result.front if front is None else front)
    tunings = local_moves(thin(front, anchors), result.knobs, factor)
    if reach:
        tunings += reach_moves(thin(front, reach), result.knobs)
    if joint:
        shape, _ = simplify(front, 0.002, 12)
        tunings += joint_moves([p for p in shape for _ in range(joint)], result.knobs,
                               joint_factor, seed=seed)
    if result.study is not None and proposals:
        dists = {k.key: distribution(k) for k in result.knobs}
        tunings += [{**result.fixed, **result.study.ask(dists).params}
                    for _ in range(proposals)]
    if own:
        done = {_key(t.overrides) for t in result.tried}
        tunings = [t for t in tunings if _key(t) not in done]
    got = evaluate(tunings) if tunings else []
    challengers = [Tried(o, b, "challenge") for o, b in zip(tunings, got, strict=True)]
    beaten = [(c, f) for c in challengers if (f := beats(c, front, tol)) is not None]
    return Certificate(challengers, beaten, tol)
