"""studies.paper.search's frontier as a curve: the power law between neighbouring points
(exact on y = c x^-k, the chord's bias it removes), the margin in both objectives against
its definition, the simplification a stored frontier is (every point left out within its
tolerance), the polish's midpoints, and the validation tune stores after a search."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hycosim.studies.controllers import Knob
from hycosim.studies.paper.search import (
    Tried,
    beats,
    beats_both,
    both_margin,
    margin,
    midpoint,
    simplify,
)

SEEDS = range(5)


def _pt(x: float, y: float, **o) -> Tried:
    return Tried(o or {"x": x}, {s: (x, y) for s in SEEDS})


def _hyperbola(xs, c: float = 0.77, k: float = 1.0) -> list[Tried]:
    return [_pt(x, c * x ** -k) for x in xs]


def test_a_point_on_a_power_law_never_beats_two_points_of_it():
    # the MPC's frontiers: error x effort nearly constant; a tuning on the curve between
    # two stored points 4x apart in effort beat the chord by 11 %, not the curve
    front = _hyperbola([1.0, 4.0])
    for k in (0.5, 1.0, 1.7):
        front = _hyperbola([1.0, 4.0], k=k)
        for x in np.linspace(1.05, 3.9, 12):
            q = _pt(x, 0.77 * x ** -k)
            assert margin(q, front) == pytest.approx(0.0, abs=1e-9)
            assert beats(q, front) is None and not beats_both(q, front)
            chord = 0.77 + (0.77 * 4.0 ** -k - 0.77) * (x - 1.0) / 3.0
            assert q.y < chord  # the chord lies above the curve: the old false beats
    # 3 % below the curve in error at the same effort: beats it (2 %), but not in both
    q = _pt(2.0, 0.97 * 0.77 / 2.0)
    assert beats(q, _hyperbola([1.0, 4.0])) is not None
    assert not beats_both(q, _hyperbola([1.0, 4.0]))


def test_margin_is_the_common_factor_onto_the_curve():
    front = _hyperbola([1.0, 2.0, 4.0])
    for t in (-0.2, -0.03, 0.0, 0.01, 0.05, 0.3):
        # (x, y) e^-t lies on y = 0.77 / x when x y e^-2t = 0.77
        x = 1.7
        q = _pt(x, 0.77 * math.exp(-2 * t) / x)
        assert margin(q, front) == pytest.approx(t, abs=1e-9)
        # beats_both with tol is margin > log(1 + tol) inside the curve's range
        assert beats_both(q, front) == (t > math.log(1.02))
    # beyond the cheap end the curve is flat at the end point's error
    q = _pt(0.5, 0.77 * math.exp(-0.1))
    assert margin(q, front) == pytest.approx(0.1, abs=1e-9)
    assert margin(Tried({}, None), front) == -math.inf


def test_the_both_margin_stops_at_the_frontiers_dearest_effort():
    # what the study reports as the best hand tuning's margin: as beats_both counts it
    front = _hyperbola([1.0, 2.0, 4.0])
    # dearer than the whole frontier with half its error: margin() says +69 % (the flat
    # extension), yet it beats no point in effort: at best it is the dearest point's match
    q = _pt(5.0, 0.5 * 0.77 / 4.0)
    assert margin(q, front) == pytest.approx(math.log(2.0), abs=1e-9)
    assert both_margin(q, front) == pytest.approx(math.log(4.0 / 5.0), abs=1e-12)
    assert not beats_both(q, front, tol=0.0)
    # inside the curve's range both agree, and beats_both(tol) is both_margin > log(1 + tol)
    for t in (-0.1, 0.01, 0.03, 0.15):
        q = _pt(1.7, 0.77 * math.exp(-2 * t) / 1.7)
        assert both_margin(q, front) == pytest.approx(t, abs=1e-9)
        assert beats_both(q, front) == (both_margin(q, front) > math.log(1.02))
    # a point near the dearest end: its margin is cut where its effort reaches the end
    q = _pt(3.9, 0.5 * 0.77 / 3.9)
    assert both_margin(q, front) == pytest.approx(math.log(4.0 / 3.9), abs=1e-12)
    assert both_margin(Tried({}, None), front) == -math.inf


def test_simplify_keeps_the_fewest_points_within_its_tolerance():
    rng = np.random.default_rng(2)
    xs = np.sort(rng.uniform(0.1, 5.0, 120))
    # a curve with a bend in log-log (two power laws) and a little scatter below it
    ys = np.where(xs < 1.0, 0.8 * xs ** -2.0, 0.8 * xs ** -0.7) * (1 - 0.003 * rng.random(120))
    front = [_pt(float(x), float(y)) for x, y in zip(xs, ys, strict=True)]
    kept, dev = simplify(front, tol=0.01)
    assert kept[0] is min(front, key=lambda p: p.x) and kept[-1] is max(front, key=lambda p: p.x)
    assert len(kept) < 12  # a hundred points, two power laws: a handful
    left = [p for p in front if p not in kept]
    assert max(abs(margin(p, kept)) for p in left) == pytest.approx(dev)
    assert dev <= math.log(1.01)
    # at most `most` points: then the deviation says how far the rest lie
    few, dev3 = simplify(front, tol=0.0001, most=3)
    assert len(few) == 3 and dev3 > math.log(1.0001)
    assert dev3 == pytest.approx(max(abs(margin(p, few)) for p in front if p not in few))
    assert simplify([], 0.01) == ([], 0.0)
    two = front[:2]
    assert simplify(two, 0.01) == (sorted(two, key=lambda p: p.x), 0.0)


def test_the_midpoint_is_geometric_on_log_knobs_and_rounds_integers():
    knobs = (Knob("q", 10.0, 1e5, log=True), Knob("n", 1, 60, integer=True),
             Knob("h", 0.0, 1.0), Knob("c", choices=("a", "b")))
    a = Tried({"q": 100.0, "n": 10, "h": 0.2, "c": "a", "fixed": 1}, None)
    b = Tried({"q": 10000.0, "n": 13, "h": 0.6, "c": "b", "fixed": 1}, None)
    m = midpoint(a, b, knobs)
    assert m == {"q": pytest.approx(1000.0), "n": 12, "h": pytest.approx(0.4), "c": "a",
                 "fixed": 1}
    assert isinstance(m["n"], int)


def test_validation_drops_a_candidate_that_loses_control_and_keeps_the_curve():
    from hycosim.studies.paper.tune import validate

    xs = np.geomspace(0.5, 5.0, 40)
    ys = np.where(xs < 1.5, 0.8 * xs ** -2.0, 0.8 * 1.5 ** -1.3 * xs ** -0.7)
    train = [_pt(float(x), float(y), i=i) for i, (x, y) in enumerate(zip(xs, ys, strict=True))]
    bad = {0}  # the cheap end (always a candidate) lost control on a validation seed

    def evaluate(tunings):
        return [None if t["i"] in bad else
                {100 + s: (train[t["i"]].x, train[t["i"]].y) for s in range(3)}
                for t in tunings]

    out = validate(train, evaluate, tol=0.01, keep=10)
    assert 3 <= out["candidates"] <= 30
    kept = [t.overrides["i"] for t, _, _ in out["points"]]
    assert [o["i"] for o in out["lost"]] == [0] and 0 not in kept
    # the candidates are the curve's points at half the tolerance; the cheapest one left
    # is the new end
    cands = [p.overrides["i"] for p in simplify(train, 0.005, 30)[0]]
    assert len(cands) == out["candidates"] and kept[0] == cands[1] and kept[-1] == 39
    # the stored points' seeds are both sets', each set's means kept apart
    for both, c, v in out["points"]:
        assert set(both.by_seed) == set(SEEDS) | {100, 101, 102}
        assert (c.x, c.y) == pytest.approx((v.x, v.y))
    # every validated frontier point lies within the tolerance of the stored curve
    assert out["deviation"] <= math.log(1.01)


def test_a_further_polish_improves_a_beaten_frontier_within_its_budget():
    from hycosim.studies.paper.search import certify, polish, search

    def evaluate(ts):
        return [{s: (0.5 + t["a"] + math.log(t["b"]) ** 2 + 0.01 * s,
                     1.5 - t["a"] + math.log(t["b"]) ** 2 + 0.01 * s) for s in SEEDS}
                for t in ts]

    knobs = (Knob("a", 0.0, 1.0), Knob("b", 0.1, 10.0, log=True))
    res = search(knobs, evaluate, budget=40, batch=10, seed=2, start=[{"a": 0.5, "b": 3.0}])
    cert = certify(res, evaluate, proposals=4, joint=2)
    assert not cert.converged
    res.absorb(cert.challengers)
    n, hv = len(res.tried), res.history[-1][1]
    got = polish(res, evaluate, budget=30, starts=[c for c, _ in cert.beaten], batch=10)
    assert 0 < got <= 30 and len(res.tried) == n + got
    assert {t.origin for t in res.tried[n:]} == {"polish"}
    assert res.history[-1][1] > hv  # the frontier moved
    assert polish(res, evaluate, budget=0) == 0
