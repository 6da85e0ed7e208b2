"""hycosim study tune's evaluations as fleets of tuning groups: every tuning's numbers equal
those of its own fleet (one tuning's seeds, the evaluator before), a tuning that loses
control or cannot be built still fails alone, and a call's tunings are split so that
every worker has a fleet."""

from __future__ import annotations

import pytest
from hycosim.studies.paper import evaluator as T


def _both(scenario, sets, tunings, seeds, kind):
    got = {}
    for name, fleet in (("own", None), ("groups", T.FLEET_AGENTS)):
        ev = T.Evaluator(1, fleet=fleet)
        try:
            got[name] = (ev(scenario, sets, tunings, seeds, kind), ev.failures,
                         ev.evaluations)
        finally:
            ev.close()
    return got["own"], got["groups"]


def _close(a, b, tol=1e-9):
    assert (a is None) == (b is None)
    if a is None:
        return
    assert a.keys() == b.keys()
    for s in a:
        for u, v in zip(a[s], b[s], strict=True):
            assert v == pytest.approx(u, rel=tol, abs=1e-15)


def test_mpc_tunings_in_one_fleet_equal_their_own_fleets():
    tunings = [{"controller.mpc.q_angle": q, "controller.mpc.q_rate": r,
                "controller.mpc.r_rate": rr}
               for q, r, rr in ((1000.0, 10.0, 1.0), (4000.0, 300.0, 0.5),
                                (250.0, 1.0, 2.0))]
    (own, fo, no), (grp, fg, ng) = _both("paper-noise", {"duration": 6.0}, tunings,
                                          (101, 102), "mpc")
    assert no == ng == 3 and fo == fg == []
    for a, b in zip(own, grp, strict=True):
        _close(a, b)
    # the tunings differ: the comparison is not of one run with itself
    assert len({g[101] for g in grp}) == 3
    # and they did run as one fleet (one worker: one batch of every case), not one by one
    ev = T.Evaluator(1)
    try:
        tasks = [{"key": f"{i}:{s}", "case": i, "seed": s, "base": "paper-noise",
                  "overrides": {"duration": 6.0, "controller.kind": "mpc", **t, "seed": s},
                  "values": {}} for i, t in enumerate(tunings) for s in (101, 102)]
        (one,) = ev._batches(tasks, 3, 2)
        assert [t["case"] for t in one] == [0, 0, 1, 1, 2, 2]
    finally:
        ev.close()


def test_hybrid_tunings_in_one_fleet_equal_their_own_fleets():
    tunings = [{"controller.hybrid.eps": e, "controller.mpc.q_angle": q}
               for e, q in ((3e-4, 1000.0), (1e-3, 4000.0))]
    (own, _, _), (grp, _, _) = _both("paper-bounds", {"duration": 6.0}, tunings, (101, 102),
                                     "hybrid")
    for a, b in zip(own, grp, strict=True):
        _close(a, b)


def test_a_tuning_that_loses_control_fails_alone_in_a_fleet():
    tunings = [{"controller.mpc.q_angle": 1000.0, "controller.mpc.q_rate": 10.0},
               # an MPC that barely acts: the attitude error runs away on the manoeuvre
               {"controller.mpc.q_angle": 1e-6, "controller.mpc.q_rate": 1e-6,
                "controller.mpc.r_rate": 1e3},
               {"controller.mpc.q_angle": 4000.0, "controller.mpc.q_rate": 40.0}]
    (own, fo, _), (grp, fg, _) = _both("paper-maneuver", {"duration": 6.0}, tunings, (1,),
                                       "mpc")
    assert grp[1] is None and own[1] is None
    assert [f["tuning"] for f in fg] == [tunings[1]] and fg[0]["error"] == "lost control"
    assert [(f["tuning"], f["error"]) for f in fo] == [(f["tuning"], f["error"]) for f in fg]
    for a, b in zip(own, grp, strict=True):
        _close(a, b)


def test_a_tuning_that_cannot_be_built_fails_alone_in_a_fleet():
    # a stiff ancillary LQR needs more input margin than the bounds have: the tube's
    # tightened set is empty, and that tuning alone fails
    tunings = [{"controller.tube.lqr_q_angle": 2000.0},
               {"controller.tube.lqr_q_angle": 3e4},
               {"controller.tube.lqr_q_angle": 500.0}]
    (own, fo, _), (grp, fg, _) = _both("paper-bounds", {"duration": 6.0}, tunings, (101,),
                                       "tube")
    assert [g is None for g in grp] == [False, True, False] == [o is None for o in own]
    assert [f["tuning"] for f in fg] == [tunings[1]] and fg[0]["error"]
    for a, b in zip(own, grp, strict=True):
        _close(a, b)


def test_a_calls_tunings_are_split_so_every_worker_has_a_fleet():
    # 12 tunings of 4 seeds of 4 agents on 2 workers: two fleets of 6 tunings (96 agents)
    assert T.fleet_size(12, 4, 4, 2) == 96
    assert T.fleet_size(13, 4, 4, 2) == 7 * 16
    # at most the cap, at least one tuning's agents
    assert T.fleet_size(100, 4, 4, 2, most=128) == 128
    assert T.fleet_size(3, 40, 4, 2, most=64) == 160
    assert T.fleet_size(1, 4, 4, 8) == 16


def test_an_empty_call_runs_nothing():
    ev = T.Evaluator(1)
    try:
        assert ev("paper-noise", {}, [], (101,), "mpc") == [] and ev.evaluations == 0
    finally:
        ev.close()
