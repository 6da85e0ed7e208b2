"""hycosim study tune, small and real: a regime searched into a folder that holds another
regime's search updates it in place (the other record kept, each regime's time stored),
the hybrid's search starts from the MPC's and the tube's stored frontiers, and a tuning
that loses control on a seed is a failed evaluation with its cause."""

from __future__ import annotations

import pytest
from hycosim.studies.paper import plan
from hycosim.studies.paper import tune as T


@pytest.fixture
def small(monkeypatch):
    monkeypatch.setitem(T.BUDGETS, "test", {"base": 4, "per_knob": 0, "cap": 4, "law_cap": 4,
                                        "batch": 4, "walkers": 1, "anchors": 1,
                                        "proposals": 0, "joint": 0, "rounds": 1})
    monkeypatch.setattr(T, "TRAIN_SEEDS", (101,))
    monkeypatch.setattr(T, "VALIDATION_SEEDS", (105,))
    monkeypatch.setattr(T, "KEEP", 3)


def test_a_second_regime_updates_the_file_and_keeps_the_first(small, tmp_path):
    T.tune(tmp_path, regimes=["a"], archs=["pd"], budget="test", workers=1,
           sets={"duration": 6.0})
    first = plan.load_tunings(tmp_path / "tunings.toml")
    lines = []
    T.tune(tmp_path, regimes=["b"], archs=["pd"], budget="test", workers=1,
           sets={"duration": 6.0}, progress=lines.append)
    both = plan.load_tunings(tmp_path / "tunings.toml")
    assert any("updating" in line for line in lines)
    assert both["regimes"]["a"] == first["regimes"]["a"]
    assert set(both["regimes"]) == {"a", "b"}
    assert set(both["meta"]["time"]) == {"a", "b"}
    (b_pd,) = both["meta"]["time"]["b"]
    assert b_pd["archs"] == ["pd"]
    assert b_pd["wall_s"] > 0 and both["meta"]["validation_seeds"] == [105]
    rec = both["regimes"]["b"]["pd"]
    assert 1 <= len(rec["points"]) <= 3 and rec["validation"]["candidates"] >= 1
    assert {"x_val", "y_val"} <= set(rec["points"][0])
    # another architecture searched in (b) later: its time beside pd's, pd's record kept
    T.tune(tmp_path, regimes=["b"], archs=["lqr"], budget="test", workers=1,
           sets={"duration": 6.0})
    three = plan.load_tunings(tmp_path / "tunings.toml")
    assert [e["archs"] for e in three["meta"]["time"]["b"]] == [["pd"], ["lqr"]]
    assert three["regimes"]["b"]["pd"] == rec


def test_the_hybrid_starts_from_the_mpc_and_tube_frontiers():
    space = plan.knobs("hybrid")
    start = {k.key: (k.low if not k.choices else k.choices[0]) for k in space}
    mpc = [{"controller.mpc.q_angle": float(q), "controller.mpc.q_rate": 1.0}
           for q in (10, 100, 1000, 1e4, 1e5)]
    tube = [{"controller.tube.lqr_q_angle": float(q)} for q in (100, 1000, 1e4)]
    done = {"mpc": {"points": [{"tuning": t} for t in mpc]},
            "tube": {"points": [{"tuning": t} for t in tube]}}
    got = T.anchors("a", "hybrid", start, space, done)
    # every MPC point, each under the scenario's guard and the widest one; three tube
    # points
    assert len(got) == 5 * 2 + 3
    top = next(k for k in space if k.key == "controller.hybrid.eps").high
    qs = sorted({g["controller.mpc.q_angle"] for g in got})
    assert qs[0] == 10.0 and qs[-1] == 1e5
    assert sum(g["controller.hybrid.eps"] == top for g in got) == 5
    assert all(set(g) == set(start) for g in got)
    # a law starts from the hybrid's frontier, without the error guard's eps
    law = plan.knobs("sw_constraint")
    lstart = {k.key: (k.low if not k.choices else k.choices[0]) for k in law}
    hyb = {"hybrid": {"points": [{"tuning": {**start, "controller.mpc.q_angle": 50.0}}]}}
    (one,) = T.anchors("a", "sw_constraint", lstart, law, hyb)
    assert one["controller.mpc.q_angle"] == 50.0 and "controller.hybrid.eps" not in one
    assert T.anchors("a", "pd", {"controller.pd.omega": 10.0}, plan.knobs("pd"), done) == []


def test_a_run_that_loses_control_fails_its_evaluation():
    ev = T.Evaluator(1)
    try:
        # an MPC that barely acts: the attitude error runs away on the manoeuvre
        got = ev("paper-maneuver", {"duration": 6.0}, [
            {"controller.mpc.q_angle": 1e-6, "controller.mpc.q_rate": 1e-6,
             "controller.mpc.r_rate": 1e3}], (1,), "mpc")
    finally:
        ev.close()
    assert got == [None]
    assert [f["error"] for f in ev.failures] == ["lost control"]


class _Curve:
    """A stand-in evaluator (the same interface): PD tunings on a known curve, effort
    omega and error (1 + (zeta - 0.7)^2) / omega per seed, so a short search leaves
    room for its certificate to beat it."""

    def __init__(self, workers=None, dask=None):
        self.failures, self.evaluations, self.cpu_s = [], 0, 0.0

    def __call__(self, scenario, sets, tunings, seeds, kind):
        self.evaluations += len(tunings)
        out = []
        for t in tunings:
            w, z = t["controller.pd.omega"], t["controller.pd.zeta"]
            out.append({s: (w * (1 + 1e-3 * (s % 3)), (1 + (z - 0.7) ** 2) / w)
                        for s in seeds})
        return out

    def close(self):
        pass


def test_a_last_round_that_is_beaten_leaves_its_challengers_on_the_stored_frontier(
        small, tmp_path, monkeypatch):
    from hycosim.studies.paper.search import Tried, beats

    monkeypatch.setattr(T, "Evaluator", _Curve)
    monkeypatch.setitem(T.BUDGETS, "test", {**T.BUDGETS["test"], "anchors": 2, "rounds": 1})
    res = T.tune(tmp_path, regimes=["a"], archs=["pd"], budget="test", workers=1)
    rec = res["regimes"]["a"]["pd"]
    assert not rec["converged"] and rec["beaten"]  # the curve leaves room: it is beaten
    stored = [Tried(p["tuning"], {101: (p["x"], p["y"])}) for p in rec["points"]]
    # what beat the frontier joined it before it was stored: none beats the stored points
    for b in rec["beaten"]:
        assert beats(Tried(b["tuning"], {101: (b["x"], b["y"])}), stored) is None
    # and is counted once among the evaluations
    assert rec["evaluations"] == rec["search_evaluations"] + rec["challengers"]
