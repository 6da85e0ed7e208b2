"""studies.paper.search: the frontier search and its certificate on problems whose Pareto
front is known in closed form, the exact 2-D hypervolume against a brute-force count, and
Holm's correction against its definition."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies.controllers import Knob
from hycosim.studies.paper.search import (
    Tried,
    beats,
    beats_both,
    certify,
    hypervolume,
    joint_moves,
    local_moves,
    margin,
    pareto_front,
    reach_moves,
    search,
)
from hycosim.studies.paper.stats import Family, holm, p_below_zero

SEEDS = range(6)


def _problem(noise: float = 0.0, base: float = 0.0):
    """Two knobs a in [0, 1] (the trade-off) and b in [0.1, 10] (log; only b = 1 is on the
    front): effort a + (log b)^2, error (1 - a) + (log b)^2, plus a per-seed offset that
    is the same for every tuning (paired seeds) and, with ``noise``, a small per-run part.
    The front is effort + error = 1 at b = 1 (hypervolume against (2, 2): 4 - 1/2 - 1 =
    2.5 exactly, the triangle below the line excluded)."""
    rng = np.random.default_rng(7)
    offset = {s: 0.01 * s for s in SEEDS}
    calls = []

    def evaluate(tunings):
        calls.append(len(tunings))
        out = []
        for t in tunings:
            a, lb = t["a"], math.log(t["b"])
            out.append({s: (base + a + lb * lb + offset[s] + noise * rng.standard_normal(),
                            base + 1 - a + lb * lb + offset[s] + noise * rng.standard_normal())
                        for s in SEEDS})
        return out

    knobs = (Knob("a", 0.0, 1.0), Knob("b", 0.1, 10.0, log=True))
    return knobs, evaluate, calls


def test_hypervolume_is_exact_against_a_brute_force_count():
    rng = np.random.default_rng(1)
    pts = [tuple(p) for p in rng.uniform(0, 1, (15, 2))]
    ref = (1.2, 1.1)
    # count the cells of a fine grid that some point dominates
    g = np.linspace(0, 1.2, 1201)[:-1] + 0.0005, np.linspace(0, 1.1, 1101)[:-1] + 0.0005
    X, Y = np.meshgrid(*g, indexing="ij")
    dom = np.zeros(X.shape, bool)
    for x, y in pts:
        dom |= (X >= x) & (Y >= y)
    assert hypervolume(pts, ref) == pytest.approx(dom.sum() * 0.001 * 0.001, abs=2e-3)
    # dominated points and points beyond the reference add nothing
    assert hypervolume(pts + [(1.0, 1.0), (5.0, 0.0)], ref) == hypervolume(pts, ref)
    assert hypervolume([], ref) == 0.0


def test_the_search_finds_the_known_front_and_certifies_it():
    # (errors kept off 0 by `base`: a relative 2 % of an error near 0 is no test)
    knobs, evaluate, calls = _problem(base=0.5)
    res = search(knobs, evaluate, budget=400, batch=10, seed=3, start=[{"a": 0.5, "b": 5.0}])
    assert sum(calls) == 400 and max(calls) == 10
    assert {t.origin for t in res.tried} == {"start", "search", "polish"}
    assert res.tried[0].origin == "start" and res.tried[0].overrides == {"a": 0.5, "b": 5.0}
    # the history is monotone and ends near the best the front allows in the box the
    # reference point draws
    hv = [h for _, h in res.history]
    assert all(b >= a - 1e-15 for a, b in zip(hv, hv[1:], strict=False))
    front = res.front
    off = np.mean([0.01 * s for s in SEEDS])
    for p in front[len(front) // 4: -len(front) // 4 or None]:
        # interior front points lie on effort + error = 2 (+ the seeds' mean offset)
        assert p.x + p.y == pytest.approx(2 + 2 * off, abs=0.03)
    # no tuning of the true front beats the found one by 2 % in both (search.margin)
    true = [{"a": a, "b": 1.0} for a in np.linspace(0.0, 1.0, 51)]
    assert max(margin(Tried(t, g), front) for t, g in zip(true, evaluate(true), strict=True)
               ) < math.log(1.02)
    # the certificate on the exact front finds nothing (tests/studies/paper/test_search.py
    # has more)
    exact = search(knobs, evaluate, budget=21, batch=21, seed=0, start=true[::5], explore=1.0)
    cert = certify(exact, evaluate, proposals=6, tol=0.02)
    assert len(cert.challengers) >= 6
    assert cert.converged, [(c.overrides, f.overrides) for c, f in cert.beaten[:3]]


def test_a_truncated_search_is_not_certified():
    # two evaluations, both far from the front (b = 5): a move of b towards 1 beats them
    knobs, evaluate, _ = _problem()
    res = search(knobs, evaluate, budget=2, batch=2, seed=0,
                 start=[{"a": 0.2, "b": 5.0}, {"a": 0.8, "b": 5.0}])
    cert = certify(res, evaluate, proposals=0, factor=2.0)
    assert not cert.converged
    challenger, beaten = cert.beaten[0]
    assert challenger.y < beaten.y * 0.98 and challenger.origin == "challenge"


def test_failed_evaluations_are_kept_and_never_on_the_front():
    knobs, evaluate, _ = _problem()

    def flaky(tunings):
        got = evaluate(tunings)
        return [None if t["a"] > 0.9 else g for t, g in zip(tunings, got, strict=True)]

    res = search(knobs, flaky, budget=30, batch=10, seed=1, start=[{"a": 0.95, "b": 1.0}])
    assert res.failed and res.failed[0].overrides["a"] == 0.95
    assert all(p.ok for p in res.front)


def test_beats_needs_a_paired_interval_below_zero():
    f = Tried({"k": 1}, {s: (1.0, 1.0 + 0.1 * s) for s in SEEDS})
    # lower on average by 5 %, but only through one seed: the interval straddles 0
    q = Tried({"k": 2}, {s: (1.0, 1.0 + 0.1 * s - (0.3 if s == 0 else 0.0)) for s in SEEDS})
    assert q.y < f.y * 0.98 and beats(q, [f]) is None
    # lower on every seed by 10 %: beats
    r = Tried({"k": 3}, {s: (1.0, 0.9 * (1.0 + 0.1 * s)) for s in SEEDS})
    assert beats(r, [f]) is f
    # as good but at 3 % more effort than the frontier point: set against it, not better
    e = Tried({"k": 4}, {s: (1.03, 0.99 * (1.0 + 0.1 * s)) for s in SEEDS})
    assert beats(e, [f]) is None
    # dearer than the whole frontier, however much better: it dominates no frontier point
    d = Tried({"k": 5}, {s: (2.0, 0.5 * (1.0 + 0.1 * s)) for s in SEEDS})
    assert beats(d, [f]) is None
    # cheaper and better than the cheapest point: it dominates it
    c = Tried({"k": 6}, {s: (0.5, 0.9 * (1.0 + 0.1 * s)) for s in SEEDS})
    assert beats(c, [f]) is f
    # between two frontier points, against the power law through them: (1, 1) and
    # (3, 0.5) give 0.5 ** (log 2 / log 3) = 0.6458 at effort 2; 0.62 is 4 % below it
    g = Tried({"k": 7}, {s: (3.0, 0.5) for s in SEEDS})
    h = Tried({"k": 8}, {s: (1.0, 1.0) for s in SEEDS})
    m = Tried({"k": 9}, {s: (2.0, 0.62 + 0.001 * s) for s in SEEDS})
    assert beats(m, [h, g]) is not None
    assert beats(Tried({"k": 10}, {s: (2.0, 0.64) for s in SEEDS}), [h, g]) is None


def test_local_moves_move_one_knob_at_a_time_within_the_range():
    knobs = (Knob("a", 0.0, 1.0), Knob("b", 0.1, 10.0, log=True), Knob("c", choices=(1, 2, 3)))
    p = Tried({"a": 1.0, "b": 1.0, "c": 1, "fixed": "x"}, {0: (1.0, 1.0)})
    moves = local_moves([p], knobs, factor=2.0)
    # a linear knob moves by a quarter of its range times (factor - 1); up is clipped to
    # the range (1.0 itself: no move), and a clipped move that changes nothing is dropped
    assert {"a": 0.75, "b": 1.0, "c": 1, "fixed": "x"} in moves
    assert {"a": 1.0, "b": 2.0, "c": 1, "fixed": "x"} in moves
    assert {"a": 1.0, "b": 0.5, "c": 1, "fixed": "x"} in moves
    assert {"a": 1.0, "b": 1.0, "c": 2, "fixed": "x"} in moves
    assert all(sum(m[k] != p.overrides[k] for k in "abc") == 1 for m in moves)
    assert len(moves) == 4  # a up and c down are clipped away


def test_pareto_front_drops_dominated_failed_and_duplicate_points():
    pts = [Tried({"i": i}, {0: xy}) for i, xy in enumerate(
        [(1.0, 3.0), (2.0, 2.0), (2.0, 2.0), (3.0, 3.0), (3.0, 1.0)])]
    pts.append(Tried({"i": 9}, None))
    assert [p.overrides["i"] for p in pareto_front(pts)] == [0, 1, 4]


def test_holm_follows_its_step_down_definition():
    # m = 4 at alpha 0.05: thresholds 0.0125, 0.0167, 0.025, 0.05 for the sorted p
    assert holm([0.01, 0.04, 0.03, 0.005]) == [True, False, False, True]
    assert holm([0.01, 0.015, 0.024, 0.049]) == [True, True, True, True]
    # the step-down stops at the first acceptance even where a later p is below its own
    # threshold (0.049 <= 0.05, but 0.026 > 0.0167 stopped it)
    assert holm([0.001, 0.03, 0.026, 0.049]) == [True, False, False, False]
    assert holm([]) == []


def test_bad_knobs_and_budgets_are_refused():
    knobs, evaluate, _ = _problem()
    with pytest.raises(ParameterError, match=r"`budget` and `batch` must be >= 1; got 0, 4"):
        search(knobs, evaluate, budget=0, batch=4)
    with pytest.raises(ParameterError, match="`knobs` must name at least one knob"):
        search((), evaluate, budget=4)
    with pytest.raises(ParameterError, match="first batch had no successful evaluation"):
        search(knobs, lambda ts: [None] * len(ts), budget=4, batch=4)


def test_joint_moves_move_every_numeric_knob_within_one_step():
    knobs = (Knob("a", 0.0, 1.0), Knob("b", 0.1, 10.0, log=True), Knob("c", choices=(1, 2)))
    p = Tried({"a": 0.5, "b": 1.0, "c": 2}, {0: (1.0, 1.0)})
    moves = joint_moves([p] * 50, knobs, factor=2.0, seed=4)
    assert len(moves) == 50 and all(m["c"] == 2 for m in moves)
    a = np.array([m["a"] for m in moves])
    b = np.array([m["b"] for m in moves])
    assert np.all(np.abs(a - 0.5) <= 0.25 + 1e-12) and np.all((b >= 0.5) & (b <= 2.0))
    assert (a != 0.5).all() and (b != 1.0).all()
    assert moves == joint_moves([p] * 50, knobs, factor=2.0, seed=4)  # seeded


def test_beats_both_needs_two_percent_in_effort_and_error():
    f = [Tried({"k": 1}, {0: (1.0, 1.0)}), Tried({"k": 2}, {0: (3.0, 0.5)})]
    # 2 % worse: (1.938, 0.632) < 0.5 ** (log 1.938 / log 3) = 0.659 (the power law)
    assert beats_both(Tried({}, {0: (1.9, 0.62)}), f)
    assert not beats_both(Tried({}, {0: (2.0, 0.635)}), f)  # 0.648 > 0.638 at 2.04
    assert beats_both(Tried({}, {0: (0.5, 0.5)}), f)  # cheaper and better than the cheapest
    assert not beats_both(Tried({}, {0: (4.0, 0.1)}), f)  # dearer than the whole frontier
    assert not beats_both(Tried({}, None), f)


def test_the_family_decides_with_holm_in_its_second_pass():
    rng = np.random.default_rng(0)
    strong = rng.normal(-1.0, 0.3, 12)  # clearly below 0
    weak = rng.normal(-0.09, 0.3, 12)   # uncorrected p just under 0.05 (checked below)
    p_weak = p_below_zero(weak)
    assert 0.01 < p_weak < 0.05
    fam = Family()
    tests = {f"k{i}": strong if i == 0 else weak for i in range(4)}
    first = {k: fam.better(k, d) for k, d in tests.items()}
    assert all(first.values()) and fam.size == 4  # uncorrected: all four
    fam.close()
    second = {k: fam.better(k, d) for k, d in tests.items()}
    # Holm: k0 at alpha/4 passes; the weak ones need p <= alpha/3 and fail (step-down stops)
    assert second == {"k0": True, "k1": False, "k2": False, "k3": False}
    assert fam.better("exact", [-1e-9]) is True and fam.better("exact", [0.0]) is False
    with pytest.raises(KeyError, match="'new' was not made in the first pass"):
        fam.better("new", weak)


def test_p_below_zero_is_scipys_one_sided_paired_test():
    from scipy.stats import ttest_rel

    rng = np.random.default_rng(3)
    a, b = rng.normal(1.0, 0.2, 9), rng.normal(1.1, 0.2, 9)
    assert p_below_zero(a - b) == pytest.approx(ttest_rel(a, b, alternative="less").pvalue,
                                                rel=1e-12)
    assert p_below_zero([-0.5] * 4) == 0.0 and p_below_zero([0.5] * 4) == 1.0
    assert math.isnan(p_below_zero([-1.0]))


def test_reach_moves_take_each_knob_to_its_ends_and_a_decade_away():
    knobs = (Knob("a", 0.0, 1.0), Knob("b", 0.01, 100.0, log=True),
             Knob("n", 2, 40, integer=True), Knob("c", choices=(1, 2, 3)))
    p = Tried({"a": 0.5, "b": 1.0, "n": 10, "c": 2, "fixed": "x"}, {0: (1.0, 1.0)})
    moves = reach_moves([p], knobs)
    changed = [{k: m[k] for k in "abnc" if m[k] != p.overrides[k]} for m in moves]
    assert all(len(c) == 1 and m["fixed"] == "x" for c, m in zip(changed, moves, strict=True))
    assert sorted(c["a"] for c in changed if "a" in c) == [0.0, 1.0]
    assert sorted(c["b"] for c in changed if "b" in c) == pytest.approx([0.01, 0.1, 10.0, 100.0])
    assert sorted(c["n"] for c in changed if "n" in c) == [2, 40]
    assert sorted(c["c"] for c in changed if "c" in c) == [1, 3]
    # at a range's end, the move to that end is no move, and a decade clipped to it no other
    q = Tried({**p.overrides, "b": 100.0}, {0: (1.0, 1.0)})
    assert sorted(m["b"] for m in reach_moves([q], knobs) if m["b"] != 100.0
                  ) == pytest.approx([0.01, 10.0])


def test_the_certificate_reaches_a_gain_far_from_the_frontier_that_small_moves_miss():
    # error falls only where b is near its range's top (a cliff at b = 5): moves by 1.5
    # from b = 1 never see it, the far moves do; evaluations the search made are not rerun
    knobs = (Knob("a", 0.0, 1.0), Knob("b", 0.1, 10.0, log=True))

    def evaluate(tunings):
        return [{s: (t["a"] + 0.01 * s, (1 - t["a"]) * (0.5 if t["b"] > 5 else 1.0) + 1.0
                     + 0.01 * s) for s in SEEDS} for t in tunings]

    # the last start is a far move of the second (b to its range's bottom), of equal runs
    start = [{"a": a, "b": 1.0} for a in (0.2, 0.5, 0.8)] + [{"a": 0.5, "b": 0.1}]
    res = search(knobs, evaluate, budget=4, batch=4, seed=0, start=start, explore=1.0)
    assert start[3] in reach_moves(res.front, knobs)
    near = certify(res, evaluate, proposals=0, anchors=3)
    assert near.converged
    far = certify(res, evaluate, proposals=0, anchors=3, reach=3)
    assert not far.converged and all(c.overrides["b"] > 5 for c, _ in far.beaten)
    # a move the search already evaluated is not run again
    assert not any(c.overrides in start for c in far.challengers)
