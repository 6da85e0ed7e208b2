"""hycosim study tune: a real (small) search through the sweep's batch runner, stored as
TOML and read back; its rows equal hycosim sweep's for the same tuning and seeds."""

from __future__ import annotations

import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies.paper import plan
from hycosim.studies.paper import tune as T
from hycosim.studies.paper.evaluator import _agents_mean


@pytest.fixture
def small(monkeypatch):
    monkeypatch.setitem(T.BUDGETS, "test", {"base": 6, "per_knob": 0, "cap": 6, "law_cap": 6,
                                        "batch": 3, "walkers": 2, "anchors": 2, "proposals": 2,
                                        "rounds": 2})
    monkeypatch.setattr(T, "TRAIN_SEEDS", (101, 102))


def test_a_small_search_is_stored_and_read_back(small, tmp_path):
    res = T.tune(tmp_path, regimes=["a"], archs=["pd"], budget="test", workers=1,
                 sets={"duration": 6.0})
    rec = res["regimes"]["a"]["pd"]
    assert rec["search_evaluations"] == 6 and rec["evaluations"] > 6  # + the certificate
    assert rec["certificate_rounds"] in (1, 2) and (rec["converged"] or
                                                    rec["certificate_rounds"] == 2)
    hv = [h for _, h in rec["hypervolume"]]
    assert all(b >= a for a, b in zip(hv, hv[1:], strict=False)) and hv[-1] > 0
    assert 1 <= len(rec["points"]) <= T.KEEP
    # the scenario's own tuning was the first evaluation: the frontier is at least as good
    assert isinstance(rec["converged"], bool)
    back = plan.load_tunings(tmp_path / "tunings.toml")
    assert back["regimes"]["a"]["pd"]["points"] == rec["points"]
    assert back["meta"]["train_seeds"] == [101, 102]


def test_a_stored_point_reruns_to_the_same_numbers_through_hycosim_sweep(small, tmp_path):
    from hycosim.studies.sweep import run_sweep

    res = T.tune(tmp_path / "t", regimes=["a"], archs=["pd"], budget="test", workers=1,
                 sets={"duration": 6.0})
    p = res["regimes"]["a"]["pd"]["points"][0]
    spec = {"name": "rerun", "base": "paper-noise", "seeds": [101, 102],
            "set": {"duration": 6.0, "controller.kind": "pd", **p["tuning"]},
            "metrics": ["rms_attitude_error_after_onset_rad", "rms_torque_rate_Nm_per_s"]}
    rows = run_sweep(spec, tmp_path / "s", workers=1, figures=False, progress=False,
                     batch=2).rows
    x = sum(_agents_mean(r, "rms_torque_rate_Nm_per_s") for r in rows) / 2
    y = sum(_agents_mean(r, "rms_attitude_error_after_onset_rad") for r in rows) / 2
    assert x == pytest.approx(p["x"], rel=1e-12) and y == pytest.approx(p["y"], rel=1e-12)


def test_unknown_regimes_archs_and_budgets_are_refused(tmp_path):
    with pytest.raises(ParameterError, match=r"`regime` must be one of .*got 'z'"):
        T.tune(tmp_path, regimes=["z"])
    with pytest.raises(ParameterError, match=r"`arch` must be one of .*got 'nope'"):
        T.tune(tmp_path, archs=["nope"])
    with pytest.raises(ParameterError, match=r"`budget` must be one of .*got 'huge'"):
        T.tune(tmp_path, budget="huge")
    with pytest.raises(ParameterError, match="no stored tunings at .*run `hycosim study tune`"):
        plan.load_tunings(tmp_path / "missing.toml")


def test_an_attacked_search_records_its_attacks_on_both_seed_sets(small, monkeypatch, tmp_path):
    # the MPC's search ends with the attack (here a stand-in that beats nothing and reports
    # the seeds it was given): once on the training seeds, once on the stored points on
    # the training and validation seeds; the record says so, and converged is the
    # certificate's outcome when no attack round beat the frontier
    monkeypatch.setitem(T.BUDGETS["test"], "attack", 1)
    seen = []

    def attack(front, knobs, evaluate, **kw):
        got = evaluate(front[:1])
        seen.append((sorted(got[0]), kw["default"] == plan.arch("mpc").default_point,
                     [t["controller.mpc.q_angle"] for t in kw["extra"](())[:1]]))
        return {"best_margin": 0.0}

    monkeypatch.setattr(T, "challenge_front", attack)
    res = T.tune(tmp_path, regimes=["a"], archs=["mpc"], budget="test", workers=1,
                 sets={"duration": 6.0})
    rec = res["regimes"]["a"]["mpc"]
    assert rec["attack_margins"] == [0.0] and rec["stored_attack_margins"] == [0.0]
    assert rec["converged"] == rec["certified"] and isinstance(rec["certified"], bool)
    assert [s for s, _, _ in seen] == [[101, 102], [101, 102, *plan.VALIDATION_SEEDS]]
    # with the MPC's default under every tuning and its own hand grid (q_angle 30 first)
    assert all(d and g == [30.0] for _, d, g in seen)
