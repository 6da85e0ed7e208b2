"""studies.paper.challenge: the hand tuner's attack on a frontier, on a problem whose Pareto
front is known in closed form, and its refusals (module and CLI)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies.cli import main
from hycosim.studies.controllers import Knob
from hycosim.studies.paper.challenge import challenge, challenge_front

SEEDS = range(5)
KNOBS = (Knob("a", 0.0, 1.0), Knob("b", 0.01, 100.0, log=True))


def evaluate(tunings):
    """Effort a + (log b)^2, error 1 - a + (log b)^2 (+ a seed's offset, paired): the front
    is effort + error = 1 at b = 1; a failure where a > 0.97."""
    out = []
    for t in tunings:
        a, lb = t["a"], math.log(t["b"])
        out.append(None if a > 0.97 else
                   {s: (0.1 + a + lb * lb + 0.01 * s, 1.1 - a + lb * lb + 0.01 * s)
                    for s in SEEDS})
    return out


def test_a_frontier_far_off_the_true_one_is_beaten_and_the_true_one_is_not():
    # a frontier at b = 100, two decades off the front, on its range's end: moves by 1.5
    # beat it by 20 % in both, the far ones (a decade down) by more than 100 %
    off = [{"a": a, "b": 100.0} for a in (0.2, 0.5, 0.8)]
    res = challenge_front(off, KNOBS, evaluate, rounds=1)
    assert res["beating"] > 0 and res["best_margin"] > 1.0
    assert res["best"]["tuning"]["b"] <= 10.0
    # on the true front (b = 1, a spread finely) nothing beats it by 2 % in both: the
    # best a tuner finds is a point of the same line, within the power law's bend
    true = [{"a": a, "b": 1.0} for a in np.linspace(0.0, 0.95, 20)]
    res = challenge_front(true, KNOBS, evaluate, hand=[{"a": 0.5, "b": 2.0}], rounds=2)
    assert res["beating"] == 0 and res["best_margin"] < 0.02
    assert [s["stage"] for s in res["stages"]] == [
        "hand", "far, local, joint and grid moves", "climb 1 (step 1.5)", "climb 2 (step 1.25)"]
    # a = 1 (a's range end, reached by the far moves) failed, and counts as failed
    assert res["failed"] >= 1


def test_challenge_refuses_what_it_cannot_attack(tmp_path):
    with pytest.raises(ParameterError, match=r"`rounds` must be an int in \[0, 4\]; got 5"):
        challenge_front([{"a": 0.5, "b": 1.0}], KNOBS, evaluate, rounds=5)
    with pytest.raises(ParameterError, match="a frontier point fails on the challenge's seeds"):
        challenge_front([{"a": 0.99, "b": 1.0}], KNOBS, evaluate)
    with pytest.raises(ParameterError, match="`regime` must be one of .*; got 'z'"):
        challenge(tmp_path, "z", "mpc")
    with pytest.raises(ParameterError, match="`arch` must be one of .*; got 'nope'"):
        challenge(tmp_path, "a", "nope")
    empty = tmp_path / "tunings.toml"
    empty.write_text('[meta]\nbudget = "full"\n', encoding="utf-8")
    with pytest.raises(ParameterError, match=r"stores no search of 'mpc' in regime 'a'; got "
                                             r"the architectures \[\]"):
        challenge(tmp_path, "a", "mpc", tunings=empty)


@pytest.mark.parametrize(("argv", "message"), [
    (["study", "challenge", "--arch", "mpc"],
     r"`study challenge` needs exactly one `--regime`; got None"),
    (["study", "challenge", "--regime", "a", "--regime", "b", "--arch", "mpc"],
     r"`study challenge` needs exactly one `--regime`; got \['a', 'b'\]"),
    (["study", "challenge", "--regime", "a", "--arch", "mpc", "--duration", "3"],
     r"`--duration` is not supported by `study challenge`"),
    (["study", "challenge", "--regime", "a", "--arch", "mpc", "--quick"],
     r"`study challenge` takes only --regime, --arch, --tunings, --out and --workers"),
    (["study", "paper", "--tunings", "x.toml"],
     r"`--tunings` is not supported by `study paper` \(it is `study challenge`'s\)"),
    (["study", "paper", "--regime", "a"],
     r"`--regime` is not supported by `study paper` \(it is `study tune` and "
     r"`study challenge`'s\)"),
])
def test_the_challenge_cli_refuses_options_it_cannot_honour(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("hycosim study: error: ") and re.search(message, err)


def test_a_tuning_lucky_on_the_challenge_seeds_is_not_confirmed_on_others():
    # one tuning is 30 % better on the challenge's seeds only (their noise): the climb's
    # best there, it gains nothing on the confirmation seeds
    lucky = {"a": 0.5, "b": 1.1}

    def on_study(tunings):
        got = evaluate(tunings)
        return [None if g is None else {s: (x, y * (0.7 if t == lucky else 1.0))
                                        for s, (x, y) in g.items()}
                for t, g in zip(tunings, got, strict=True)]

    true = [{"a": a, "b": 1.0} for a in np.linspace(0.0, 0.95, 20)]
    res = challenge_front(true, KNOBS, on_study, hand=[lucky], rounds=0, confirm=evaluate)
    assert res["best"]["tuning"] == lucky and res["best_margin"] > 0.1
    first = res["confirmed"][0]
    assert first["tuning"] == lucky and first["margin"] == res["best_margin"]
    assert first["confirmed_margin"] < 0.0 and res["confirmed_margin"] < 0.02


def test_the_report_shows_stored_challenges_of_the_frontiers_stored_now(tmp_path):
    import json

    from hycosim.studies.paper import plan
    from hycosim.studies.paper.challenge import frontier_key, stored_challenges
    from hycosim.studies.paper.report import challenge_blocks

    pts = [p["tuning"] for p in plan.stored_search("a", "mpc")["points"]]
    assert frontier_key(pts) == frontier_key(pts[::-1])  # the points' order does not count
    common = {"regime": "a", "arch": "mpc", "evaluated": 300, "beating": 2,
              "best_margin": 0.031, "confirmed_margin": 0.012,
              "best": {"tuning": {"controller.mpc.q_angle": 30.0}}, "wall_s": 1, "cpu_s": 1}
    (tmp_path / "challenge_a_mpc.json").write_text(
        json.dumps({**common, "frontier_key": frontier_key(pts)}), encoding="utf-8")
    (tmp_path / "challenge_b_mpc.json").write_text(
        json.dumps({**common, "regime": "b", "frontier_key": "0" * 16}), encoding="utf-8")
    got = stored_challenges(tmp_path)
    assert [(c["regime"], c["current"]) for c in got] == [("a", True), ("b", False)]
    para, table = challenge_blocks(got)
    assert "1 stored challenge(s) attacked a frontier searched since" in para.text
    assert table.rows == [["a", plan.arch("mpc").label, 300, 2, "+3.10 %", "+1.20 %", "yes",
                           "q_angle=30"]]
    assert stored_challenges(tmp_path / "none") == [] and challenge_blocks([]) == []


def test_a_search_absorbs_the_attack_and_is_polished_where_it_was_beaten(monkeypatch):
    # `study tune`'s last certificate: a search whose frontier lies two decades off the
    # front (b = 100) is attacked; the attack's tunings join it and its frontier moves
    # toward the front
    from hycosim.studies.paper import search as S
    from hycosim.studies.paper.tune import _attack

    res = S.search(KNOBS, evaluate, budget=3, batch=3, explore=1.0,
                   start=[{"a": a, "b": 100.0} for a in (0.2, 0.5, 0.8)])
    n0 = len(res.tried)
    starts = []
    real = S._polish
    monkeypatch.setattr(S, "_polish", lambda *a, **k: (starts.extend(k["starts"]),
                                                       real(*a, **k))[1])
    first, polished = _attack(res, evaluate, refine=12, walkers=2, batch=4, seed=0, rounds=1)
    assert first > 1.0 and 0 < polished <= 12
    # the polish started from the attack's winners: tunings it evaluated, each beating
    # the frontier it attacked (b = 100) by more than 2 % in both
    assert starts and all(s.origin == "attack" and s.overrides["b"] < 100.0 for s in starts)
    assert len(res.tried) > n0 + polished  # the attack's own evaluations joined too
    assert {t.origin for t in res.tried} >= {"attack", "polish"}
    assert min(abs(math.log(p.overrides["b"])) for p in res.front) < math.log(10.0)
    # further rounds converge: within eight, an attack beats it by no more than 3 % (a
    # round climbs once here; about 2 % is the power law's bend through points of this
    # straight front, x + y = 1)
    margins = [first]
    while margins[-1] > 0.03 and len(margins) < 8:
        margins.append(_attack(res, evaluate, refine=12, walkers=2, batch=4,
                               seed=len(margins), rounds=1)[0])
    assert margins[-1] <= 0.03 and margins[-1] < 0.01 * first, margins


def test_the_stored_points_attacked_on_both_seed_sets_take_the_attacks_winners():
    # the stored frontier (training and validation seeds) two decades off the front: a
    # round's winners replace its points, split again into the two sets' parts
    from hycosim.studies.paper.plan import TRAIN_SEEDS, VALIDATION_SEEDS
    from hycosim.studies.paper.search import Tried
    from hycosim.studies.paper.tune import attack_stored

    seeds = (*TRAIN_SEEDS, *VALIDATION_SEEDS)

    def both(tunings):
        return [None if g is None else {s: g[i % 5] for i, s in enumerate(seeds)}
                for g in evaluate(tunings)]

    off = [{"a": a, "b": 100.0} for a in (0.2, 0.5, 0.8)]
    pts = [Tried(t, g) for t, g in zip(off, both(off), strict=True)]
    val = {"points": [(t, None, None) for t in pts], "candidates": 3, "lost": [],
           "deviation": 0.0}
    got, margins, _ = attack_stored(val, KNOBS, both, rounds=4)
    # (here 6.4, 3.8, then about 3 %: the power law through points of the straight front
    # x + y = 1 bends below it)
    assert margins[0] > 1.0 and all(m > 0.02 for m in margins[:-1])
    assert margins[-1] < 0.05 and len(margins) == 4
    assert max(abs(math.log(t.overrides["b"])) for t, _, _ in got["points"]) < math.log(10.0)
    for t, train, held in got["points"]:
        assert set(train.by_seed) == set(TRAIN_SEEDS) and set(held.by_seed) == set(
            VALIDATION_SEEDS)
        assert train.by_seed.items() <= t.by_seed.items()
    # on the true front one round gains at most the power law's bend, and the rounds end
    # there, with the points as they were and nothing run twice
    true = [{"a": a, "b": 1.0} for a in np.linspace(0.0, 0.95, 20)]
    pts = [Tried(t, g) for t, g in zip(true, both(true), strict=True)]
    val = {"points": [(t, None, None) for t in pts], "candidates": 20, "lost": [],
           "deviation": 0.0}
    got, margins, ran = attack_stored(val, KNOBS, both, rounds=4)
    assert len(margins) == 1 and margins[0] <= 0.02 and got is val and ran > 0


def test_a_tuning_the_sampler_cannot_hold_is_absorbed_as_an_evaluation_only():
    from hycosim.studies.paper.search import Tried, search

    res = search(KNOBS, evaluate, budget=3, batch=3, explore=1.0,
                 start=[{"a": a, "b": 1.0} for a in (0.2, 0.5, 0.8)])
    trials = len(res.study.trials)
    outside = {"a": 0.5, "b": 1000.0}  # b's range ends at 100
    missing = {"a": 0.4}  # no b: the scenario's own
    res.absorb([Tried(outside, evaluate([outside])[0], "hand"),
                Tried(missing, {0: (0.5, 0.6)}, "hand")])
    assert len(res.tried) == 5 and len(res.study.trials) == trials


def test_the_stored_points_stay_where_too_few_would_pass_near_the_front(monkeypatch):
    # two stored points cannot pass within 1 % of the curved front the attack finds
    # (the power law through two points of it): the points stay and the rounds end
    from hycosim.studies.paper import tune as T
    from hycosim.studies.paper.plan import TRAIN_SEEDS, VALIDATION_SEEDS
    from hycosim.studies.paper.search import Tried

    monkeypatch.setattr(T, "KEEP", 2)
    seeds = (*TRAIN_SEEDS, *VALIDATION_SEEDS)

    def both(tunings):
        return [None if g is None else {s: g[i % 5] for i, s in enumerate(seeds)}
                for g in evaluate(tunings)]

    off = [{"a": a, "b": 100.0} for a in (0.2, 0.8)]
    pts = [Tried(t, g) for t, g in zip(off, both(off), strict=True)]
    val = {"points": [(t, None, None) for t in pts], "candidates": 2, "lost": [],
           "deviation": 0.0}
    got, margins, _ = T.attack_stored(val, KNOBS, both, rounds=4)
    # (the only other early end is a round that beats by no more than 2 %)
    assert len(margins) < 4 and margins[-1] > 0.02
    assert len(got["points"]) == 2 and got["deviation"] <= 0.01
