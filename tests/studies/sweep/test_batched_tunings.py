"""Many tunings of one architecture as one fleet of tuning groups: every run's row equals
the row of its own run (issue 38), for every architecture kind and switching law, on the
compiled and the numpy path; the sweep's batching; the blocks' per-group designs; the
error paths."""

from __future__ import annotations

import contextlib
import math

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError, ShapeError
from hycosim.components.control.blocks import MPCController, TubeController
from hycosim.components.control.feedback import SaturatedFeedback
from hycosim.components.control.groups import TuningGroups
from hycosim.components.control.mpc import LinearMPC
from hycosim.components.control.tube import TubeMPC
from hycosim.components.quadrotor.attitude import attitude_switch
from hycosim.studies import sweep
from hycosim.studies.builder import build, tuning_key
from hycosim.studies.scenario import load_scenario
from hycosim.studies.simulation import simulate_seeds, simulate_tunings
from hycosim.studies.sweep import flatten_summary

TOL = 1e-9
SEEDS = [1, 2]
_LAW = "controller.hybrid.switching"
_LEVEL = "controller.hybrid.switch_level"
#: kind -> tunings (scenario overrides) that differ in their tables only; every knob kind
#: a search moves (weights, horizons, gains, the guard, the law's level).
TUNINGS = {
    "mpc": [{"controller.mpc.q_angle": 500.0, "controller.mpc.q_rate": 5.0},
            {"controller.mpc.Np": 12, "controller.mpc.Nc": 4}, {}],
    "tube": [{"controller.tube.lqr_q_angle": 1000.0}, {"controller.tube.Nc": 5},
             {"controller.tube.q_angle": 3000.0}],
    "hybrid": [{"controller.hybrid.eps": 3e-4},
               {"controller.hybrid.hysteresis": 0.0, "controller.hybrid.dwell": 0.0},
               {"controller.hybrid.dwell_edges": "to-mpc", "controller.mpc.q_angle": 4000.0,
                "controller.mpc.Nc": 6}],
    "pd": [{"controller.pd.omega": 10.0}, {"controller.pd.omega": 45.0,
                                           "controller.pd.zeta": 0.7}],
    "pid-attitude": [{"controller.pid-attitude.omega": 10.0},
                     {"controller.pid-attitude.tuning": "tube"}, {}],
    "pid": [{"controller.pid.omega": 10.0}, {"controller.pid.omega": 25.0}],
    "lqr": [{"controller.lqr.q_angle": 250.0}, {"controller.lqr.q_angle": 8000.0}],
    "constraint": [{_LAW: "constraint", _LEVEL: 0.1}, {_LAW: "constraint", _LEVEL: 0.6,
                                                      "controller.mpc.Nc": 4}],
    "disturbance": [{_LAW: "disturbance", _LEVEL: 0.1}, {_LAW: "disturbance", _LEVEL: 0.3}],
    "random": [{_LAW: "random", _LEVEL: 0.2, "controller.hybrid.switch_period": 0.3},
               {_LAW: "random", _LEVEL: 0.7}],
}
KIND = {"constraint": "hybrid", "disturbance": "hybrid", "random": "hybrid"}


def _diff(a, b, where: str = "") -> float:
    """The largest relative difference of two summaries (or rows); anything but a float
    must be equal (``wall_time_s``/``cpu_time_s`` are the batch's shares: skipped)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), (where, set(a) ^ set(b))
        return max([_diff(a[k], b[k], f"{where}.{k}") for k in a
                    if k not in ("wall_time_s", "cpu_time_s")], default=0.0)
    if isinstance(a, list):
        assert len(a) == len(b), where
        pairs = enumerate(zip(a, b, strict=True))
        return max([_diff(x, y, f"{where}[{i}]") for i, (x, y) in pairs], default=0.0)
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) and math.isnan(b) or a == b:
            return 0.0
        return abs(a - b) / max(1.0, abs(a))
    assert a == b, (where, a, b)
    return 0.0


def _scenarios(scenario: str, key: str, duration: float = 3.0):
    return [load_scenario(scenario, {"duration": duration,
                                     "controller.kind": KIND.get(key, key), **o})
            for o in TUNINGS[key]]


@pytest.mark.parametrize("key", list(TUNINGS))
def test_batched_rows_equal_the_unbatched_ones(key):
    """Each run of a fleet of tuning groups has its own run's summary: metrics, control,
    switches, solver counts (regime-bounds: bounds active, QPs solved)."""
    scs = _scenarios("regime-bounds", key)
    got, info = simulate_tunings(scs, SEEDS, traces=False)
    want = [r for sc in scs for r in simulate_seeds(sc, SEEDS)[0]]
    assert len(got) == len(want) == len(scs) * len(SEEDS)
    assert len(info.controllers) == 1  # one block serves every group
    for (_, s1), (_, s0) in zip(got, want, strict=True):
        assert s1["status"] == s0["status"]
        assert _diff(s0, s1) <= TOL
        assert _diff(flatten_summary(s0), flatten_summary(s1)) <= TOL


@pytest.mark.parametrize("kernel", ["c", "numpy"])
@pytest.mark.parametrize("scenario,key", [("paper-maneuver", "hybrid"),
                                          ("regime-worst-case", "mpc"),
                                          ("paper-fault", "tube")])
def test_batched_traces_equal_the_unbatched_ones(scenario, key, kernel, monkeypatch):
    """The traces too, to 1e-9, with the compiled kernels and with numpy (the grouped
    kernels' reference); the worst case's vertex switches at each group's own frequency,
    the fault's copies each lose their rotor."""
    if kernel == "numpy":
        monkeypatch.setenv("HYCOSIM_KERNEL", "numpy")
    scs = _scenarios(scenario, key, 2.0)
    if key == "tube":  # a tube W fits with in the fault scenario
        scs = scs[1:]
    got, _ = simulate_tunings(scs, SEEDS)
    want = [r for sc in scs for r in simulate_seeds(sc, SEEDS)[0]]
    for (tr1, s1), (tr0, s0) in zip(got, want, strict=True):
        for sig in ("state", "torque_cmd", "thrusts", "attitude_ref", "mode"):
            assert np.max(np.abs(tr1[sig] - tr0[sig])) <= TOL, sig
        assert _diff(s0, s1) <= TOL


def test_the_seeds_batch_summaries_equal_per_copy_summaries():
    """``traces=False``: the summaries computed over the whole fleet at once are the ones
    of each copy's own trace."""
    sc = load_scenario("paper-noise", {"duration": 3.0})
    full, _ = simulate_seeds(sc, [1, 2, 3])
    fast, _ = simulate_seeds(sc, [1, 2, 3], traces=False)
    assert all(tr is None for tr, _ in fast)
    for (_, a), (_, b) in zip(full, fast, strict=True):
        assert _diff(a, b) == 0.0


def _serial(batches):
    return contextlib.nullcontext(map(sweep.run_batch, batches))


def test_a_sweep_with_fleets_of_tunings_stores_the_rows_of_one_by_one(tmp_path):
    """``run_sweep(fleet=...)`` batches the cases of one architecture (its law apart) into
    fleets of tuning groups; its rows are those of the sweep run case by case."""
    spec = {"name": "t", "base": "paper-bounds", "seeds": [1, 2], "set": {"duration": 2.0},
            "cases": [{"controller.kind": "mpc", "controller.mpc.q_angle": q}
                      for q in (300.0, 1000.0, 3000.0)]
            + [{"controller.kind": "hybrid", "controller.hybrid.eps": e} for e in (3e-4, 1e-3)]
            + [{"controller.kind": "hybrid", _LAW: "constraint", _LEVEL: v}
               for v in (0.1, 0.5)]
            + [{"controller.kind": "pd", "controller.pd.omega": w} for w in (10.0, 30.0)],
            "metrics": ["rms_attitude_error_after_onset_rad", "rms_torque_rate_Nm_per_s"]}
    rows = {}
    for fleet in (None, 64):
        res = sweep.run_sweep(spec, tmp_path / str(fleet), batch=2, fleet=fleet, figures=False,
                              progress=False, executor=_serial)
        assert res.complete
        rows[fleet] = {r["key"]: r for r in res.rows}
    assert rows[None].keys() == rows[64].keys()
    for k, a in rows[None].items():
        assert _diff(a, rows[64][k]) <= TOL


def test_batches_stack_cases_that_differ_in_their_tables_only():
    """One fleet per (architecture, law, the rest of the scenario, seeds), of at most
    ``fleet`` agents; a case with other seeds or another key apart stays on its own."""
    spec = sweep.load_spec({
        "name": "b", "base": "paper-noise", "seeds": [1, 2], "set": {"duration": 1.0},
        "cases": [{"controller.kind": "mpc", "controller.mpc.q_angle": q}
                  for q in (100.0, 200.0, 300.0, 400.0, 500.0)]
        + [{"controller.kind": "mpc", "formation.k1": 1.5}]
        + [{"controller.kind": "hybrid", _LAW: "random", _LEVEL: 0.5},
           {"controller.kind": "hybrid", "controller.hybrid.eps": 1e-3}]})
    _, tasks = sweep.expand(spec)
    tasks = [t for t in tasks if not (t["case"] == 4 and t["seed"] == 2)]  # case 4: seed 1
    got = sweep.batches(tasks, 2, fleet=24)  # at most 3 cases of 2 seeds of 4 agents
    cases = sorted(sorted({t["case"] for t in b}) for b in got)
    # cases 0-3: two fleets of even size; 4 (its seeds), 5 (formation.k1) alone; the
    # hybrids apart by their law
    assert cases == [[0, 1], [2, 3], [4], [5], [6], [7]]
    assert sorted(t["key"] for b in got for t in b) == sorted(t["key"] for t in tasks)
    assert sweep.batches(tasks, 2) == sweep.batches(tasks, 2, fleet=None)


def test_tuning_key_ignores_the_tables_and_nothing_else():
    a = load_scenario("paper-noise")
    b = load_scenario("paper-noise", {"controller.mpc.q_angle": 5.0, "seed": 9,
                                      "controller.hybrid.eps": 1e-3})
    c = load_scenario("paper-noise", {"controller.du_max": [0.2, 0.2, 0.02]})
    assert tuning_key(a) == tuning_key(b) != tuning_key(c)


def test_build_refuses_tunings_it_cannot_stack():
    sc = load_scenario("paper-noise", {"duration": 1.0})
    other = load_scenario("paper-noise", {"duration": 1.0, "formation.k1": 1.5})
    with pytest.raises(ParameterError, match="differs from the base in more than"):
        build(sc, seeds=[1], tunings=[sc, other])
    with pytest.raises(ParameterError, match="needs layout='fleet'"):
        build(sc, layout="agents", tunings=[sc])
    with pytest.raises(ParameterError, match="at least one scenario"):
        build(sc, tunings=[])
    law = load_scenario("paper-noise", {"duration": 1.0, _LAW: "random"})
    with pytest.raises(ParameterError, match="one switching law"):
        build(sc, seeds=[1], tunings=[sc, law])


# ---------------------------------------------------------------- the blocks' groups

TS = 0.01
_I = np.array([0.0075, 0.0075, 0.013])
A = np.block([[np.eye(3), TS * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
B = np.vstack([np.diag(0.5 * TS ** 2 / _I), np.diag(TS / _I)])


def _kw(q: float, Nc: int) -> dict:
    return dict(Np=8, Nc=Nc, Q=np.diag([q] * 3 + [1.0] * 3), R=0.1 * np.eye(3),
                u_min=np.full(3, -0.08), u_max=np.full(3, 0.08), du_min=np.full(3, -0.01),
                du_max=np.full(3, 0.01), dt=TS)


def _mpc(q, Nc):
    return LinearMPC(A, B, **_kw(q, Nc))


def _tube(q, Nc):
    return TubeMPC(A, B, **_kw(q, Nc), w_bar=np.full(6, 1e-5))


def _drive(big, small, sizes, amp, steps=60, seed=1):
    """Drive the grouped block and one block per group with the same inputs; the largest
    difference of their outputs."""
    for b in [big, *small]:
        b.initialize(0.0)
    rng = np.random.default_rng(seed)
    worst = 0.0
    for k in range(steps):
        x = rng.normal(0, amp, (sum(sizes), 6)) * np.where(
            rng.random((sum(sizes), 1)) < 0.3, 100.0, 1.0)
        big.u["x"] = x
        big.output(k * TS)
        parts, a = [], 0
        for b, n in zip(small, sizes, strict=True):
            b.u["x"] = x[a:a + n]
            b.output(k * TS)
            parts.append(b.y["u"])
            a += n
        worst = max(worst, float(np.max(np.abs(big.y["u"] - np.vstack(parts)))))
    return worst


@pytest.mark.parametrize("kernel", ["c", "numpy"])
@pytest.mark.parametrize("cls,make,amp", [(MPCController, _mpc, 2e-4),
                                          (TubeController, _tube, 2e-3)])
def test_a_grouped_controller_is_its_groups_blocks(cls, make, amp, kernel):
    """Designs of other horizons and weights, one call for all groups (compiled: the
    designs stacked), the QPs of each group by its own design; the counts agree."""
    tunings, sizes = [(100.0, 3), (300.0, 5), (50.0, 2)], [3, 4, 2]
    big = cls("g", [make(*t) for t in tunings], instances=9, period=TS, kernel=kernel,
              groups=sizes)
    small = [cls(f"s{i}", make(*t), instances=n, period=TS, kernel=kernel)
             for i, (t, n) in enumerate(zip(tunings, sizes, strict=True))]
    assert _drive(big, small, sizes, amp) == 0.0
    assert np.array_equal(big.counts, np.vstack([b.counts for b in small]))
    assert big.counts[:, 1].sum() > 0  # QPs were solved


@pytest.mark.parametrize("kernel", ["c", "numpy"])
def test_a_grouped_switch_switches_each_group_by_its_own_guard(kernel):
    """Per group its eps, hysteresis, dwell and dwell edges (the compiled round reads them
    per instance): the modes and jumps of one switch per group."""
    t = [dict(q=100.0, Nc=3, eps=2e-3, h=5e-4, dw=0.05, de="both"),
         dict(q=300.0, Nc=5, eps=1e-3, h=0.0, dw=0.0, de="both"),
         dict(q=100.0, Nc=3, eps=3e-3, h=1e-4, dw=0.1, de="to-mpc")]
    sizes = [3, 4, 2]
    big = attitude_switch("s", [_mpc(g["q"], g["Nc"]) for g in t],
                          [_tube(g["q"], g["Nc"]) for g in t], TS, eps=[g["eps"] for g in t],
                          hysteresis=[g["h"] for g in t], dwell=[g["dw"] for g in t],
                          dwell_edges=[g["de"] for g in t], instances=9, kernel=kernel,
                          groups=sizes)
    small = [attitude_switch(f"s{i}", _mpc(g["q"], g["Nc"]), _tube(g["q"], g["Nc"]), TS,
                             eps=g["eps"], hysteresis=g["h"], dwell=g["dw"],
                             dwell_edges=g["de"], instances=n, kernel=kernel)
             for i, (g, n) in enumerate(zip(t, sizes, strict=True))]
    for b in [big, *small]:
        b.initialize(0.0)
    rng = np.random.default_rng(3)
    for k in range(200):
        x = rng.normal(0, 2e-3, (9, 6)) * (1 + np.sin(k / 20))
        big.u["x"] = x
        big.output(k * TS)
        a, ys, modes = 0, [], []
        for b, n in zip(small, sizes, strict=True):
            b.u["x"] = x[a:a + n]
            b.output(k * TS)
            ys.append(b.y["u"])
            modes.append(b.mode_index)
            a += n
        assert np.array_equal(big.y["u"], np.vstack(ys))
        assert np.array_equal(big.mode_index, np.concatenate(modes))
    assert len(big.jumps) == sum(len(b.jumps) for b in small) > 0


def test_one_design_in_two_groups_gets_its_own_solver_state():
    d = _mpc(100.0, 3)
    blk = MPCController("g", [d, d], instances=4, period=TS, groups=[2, 2])
    assert blk.designs[0] is d and blk.designs[1] is not d
    assert blk.designs[1].backend is not d.backend and blk.designs[1].H is d.H


def test_a_grouped_feedback_uses_each_groups_gain():
    K1, K2 = -np.ones((3, 6)), -2 * np.ones((3, 6))
    blk = SaturatedFeedback("f", [K1, K2], -np.ones(3), np.ones(3), instances=3, period=TS,
                            groups=[1, 2])
    blk.initialize(0.0)
    blk.u["x"] = np.full((3, 6), 0.01)
    blk.output(0.0)
    assert np.allclose(blk.y["u"], [[-0.06] * 3, [-0.12] * 3, [-0.12] * 3], atol=1e-15)


def test_group_errors_name_the_parameter():
    with pytest.raises(ShapeError, match="must sum to the instances, 4"):
        TuningGroups([1, 2], 4)
    with pytest.raises(ParameterError, match="one size >= 1 per design"):
        TuningGroups([0, 4], 4)
    with pytest.raises(ParameterError, match="need `groups`"):
        MPCController("g", [_mpc(1.0, 2), _mpc(2.0, 2)], instances=2, period=TS)
    with pytest.raises(ShapeError, match="instances of each of the 2 designs"):
        MPCController("g", [_mpc(1.0, 2), _mpc(2.0, 2)], instances=3, period=TS, groups=[3])
    with pytest.raises(ParameterError, match="must be a LinearMPC or one per tuning group"):
        MPCController("g", [_mpc(1.0, 2), "no"], instances=2, period=TS, groups=[1, 1])
    with pytest.raises(ParameterError, match="needs a fleet block"):
        TubeController("g", [_tube(1.0, 2)], period=TS, groups=[1])
    other = LinearMPC(A[:3, :3], B[:3], **{**_kw(1.0, 2), "Q": np.eye(3)})
    with pytest.raises(ParameterError, match=r"every tuning group's design needs \(n, m"):
        MPCController("g", [_mpc(1.0, 2), other], instances=2, period=TS, groups=[1, 1])
    with pytest.raises(ParameterError, match="one value or one per tuning group"):
        attitude_switch("s", [_mpc(1.0, 2)] * 2, [_tube(1.0, 2)] * 2, TS, eps=[1e-3] * 3,
                        instances=2, groups=[1, 1])
    with pytest.raises(ParameterError, match="must be 'both' or 'to-mpc'"):
        attitude_switch("s", _mpc(1.0, 2), _tube(1.0, 2), TS, eps=1e-3, dwell_edges="x")
    from hycosim.automaton.family import HybridFamily, InfNormGuard
    from hycosim.automaton.hybrid import Edge

    g = InfNormGuard("x", (0, 1), 0.1)
    with pytest.raises(ParameterError, match=r"`hysteresis` must be a number or shape \(3,\)"):
        HybridFamily("f", 3, ["A", "B"], [Edge("A", "B", g, hysteresis=np.zeros(2))], "A",
                     inputs={"x": (3, 1)})
    with pytest.raises(ParameterError, match="finite and >= 0 per instance"):
        HybridFamily("f", 3, ["A", "B"], [Edge("A", "B", g, dwell=np.array([0, -1, 0.0]))],
                     "A", inputs={"x": (3, 1)})
    with pytest.raises(ParameterError, match="`offset` must be a finite number"):
        InfNormGuard("x", (0, 1), [[0.1]])
