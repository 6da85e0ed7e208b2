"""The study's baselines and switching laws: the clipped linear feedback, the three guards,
the burst noise, the fallback causes and the scenario keys that select them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError, ShapeError
from hycosim.components.control.blocks import MPCController, TubeController
from hycosim.components.control.feedback import SaturatedFeedback
from hycosim.components.control.mpc import LinearMPC
from hycosim.components.control.switching_laws import (
    ConstraintActivityGuard,
    DisturbanceGuard,
    RandomShareGuard,
)
from hycosim.components.control.tube import TubeMPC


def _model(dt=0.1):
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt ** 2], [dt]])
    return A, B


def _mpc(A, B):
    return LinearMPC(A, B, Np=10, Nc=4, Q=np.eye(2), R=0.1 * np.eye(1), u_min=-1.0,
                     u_max=1.0, du_min=-0.2, du_max=0.2)


def test_saturated_feedback_clips_onto_both_bounds_and_logs_each_clip():
    blk = SaturatedFeedback("k", [[-10.0, -2.0]], [-1.0], [1.0], [-0.3], [0.3], instances=3,
                            period=0.1)
    blk.initialize(0.0)
    blk.u["x"] = np.array([[0.01, 0.0], [1.0, 0.0], [-0.02, 0.0]])
    blk.output(0.0)
    # K x = -0.1, -10 (rate-clipped from u_prev = 0 to -0.3), 0.2
    assert blk.y["u"][:, 0] == pytest.approx([-0.1, -0.3, 0.2])
    assert blk.clipped.tolist() == [0, 1, 0] and blk.events == [(0.0, 1, "clip")]
    blk.output(0.1)  # the rate bound is measured from the applied -0.3
    assert blk.y["u"][1, 0] == pytest.approx(-0.6) and blk.clipped[1] == 2


@pytest.mark.parametrize("kw, match", [
    (dict(K=[1.0, 2.0]), r"`K` must be a matrix"),
    (dict(u_min=[0.5]), r"`u_min` <= 0 <= `u_max`"),
    (dict(du_min=[-0.1]), r"`du_min` and `du_max` must be given together"),
    (dict(du_min=[0.1], du_max=[0.2]), r"`du_min` <= 0 <= `du_max`"),
])
def test_saturated_feedback_refuses_bad_input(kw, match):
    args = {**dict(K=[[-1.0, -1.0]], u_min=[-1.0], u_max=[1.0], du_min=None, du_max=None),
            **kw}
    with pytest.raises((ParameterError, ShapeError), match=match):
        SaturatedFeedback("k", args.pop("K"), args.pop("u_min"), args.pop("u_max"), **args)


def test_constraint_guard_is_the_largest_share_of_a_bound_the_plan_uses():
    A, B = _model()
    mpc = _mpc(A, B)
    blk = MPCController("m", mpc, instances=2)
    blk.u_prev[:] = [[0.1], [0.0]]
    g = ConstraintActivityGuard(mpc, blk, 0.5)
    X = np.array([[0.3, -0.1], [0.0, 0.0]])
    out = g(0.0, None, {"x": X})
    for i in range(2):  # the unconstrained plan, independently: dU = K z, u = u_prev + cumsum
        dU = mpc.K @ np.concatenate([X[i], blk.u_prev[i]])
        u = blk.u_prev[i, 0] + np.cumsum(dU)
        assert out[i] == pytest.approx(max(np.abs(dU).max() / 0.2, np.abs(u).max()) - 0.5)
    assert out[1] == pytest.approx(-0.5)  # at rest: no bound used
    with pytest.raises(ParameterError, match=r"`level` must be a finite number > 0; got 0.0"):
        ConstraintActivityGuard(mpc, blk, 0.0)
    with pytest.raises(ParameterError, match=r"`mpc` must be a LinearMPC"):
        ConstraintActivityGuard(None, blk, 0.5)


def test_disturbance_guard_filters_the_model_residual_scaled_by_w():
    A, B = _model()
    blk = MPCController("m", _mpc(A, B), instances=1)
    w = np.array([0.002, 0.04])
    g = DisturbanceGuard(A, B, [0.01, 0.1], blk, 0.2, dt=0.1, tau=0.2)
    x = np.array([[0.0, 0.0]])
    gain = 1.0 - np.exp(-0.5)
    for k in range(6):
        out = g(0.1 * k, None, {"x": x})
        assert g(0.1 * k, None, {"x": x}) is out  # one answer per sample time
        f = (1.0 - (1.0 - gain) ** k) * np.abs(w)
        assert out[0] == pytest.approx(max(f / [0.01, 0.1]) - 0.2)
        blk.u_prev[:] = [[0.3]]
        x = x @ A.T + blk.u_prev @ B.T + w
    assert g(0.0, None, {"x": x})[0] == pytest.approx(-0.2)  # time went back: a new run
    with pytest.raises(ParameterError, match=r"`w_bar` must be >= 0 with one entry > 0"):
        DisturbanceGuard(A, B, [0.0, 0.0], blk, 0.2, dt=0.1)


def test_random_share_guard_is_a_seeded_schedule_at_its_share():
    g = RandomShareGuard(0.3, 0.5, seeds=[1, 2, 3, 4], horizon=2000.0)
    on = np.array([g(0.5 * k + 0.2, None, {}) > 0 for k in range(4000)])
    assert abs(on.mean() - 0.3) < 4 * np.sqrt(0.3 * 0.7 / on.size)
    assert (g(10.1, None, {}) == g(10.4, None, {})).all()  # constant within a slot
    again = RandomShareGuard(0.3, 0.5, seeds=[1, 2, 3, 4], horizon=2000.0)
    assert (again.table == g.table).all()
    with pytest.raises(ParameterError, match=r"`share` must be in \[0, 1\]; got 1.5"):
        RandomShareGuard(1.5, 0.5, [1], 10.0)


def test_a_tube_fallback_names_an_infeasible_tightened_problem():
    A, B = _model()
    tube = TubeMPC(A, B, Np=10, Nc=4, Q=np.eye(2), R=0.1 * np.eye(1), u_min=[-1.0],
                   u_max=[1.0], du_min=[-0.2], du_max=[0.2], w_bar=[1e-4, 1e-3])
    blk = TubeController("t", tube, instances=2, kernel="numpy")
    X, U_prev = np.array([[0.0, 0.0], [50.0, 0.0]]), np.zeros((2, 1))
    empty = blk._tightened_empty(X, U_prev, np.zeros((2, 2)), np.zeros((2, 1)))
    assert empty.tolist() == [False, True]  # x far from z: no nominal move keeps u inside


def test_scenario_keys_of_the_laws_and_the_bursts():
    from hycosim.studies.scenario import load_scenario

    sc = load_scenario("paper-bursts")
    assert sc.disturbance.burst_period == 5.0
    with pytest.raises(ParameterError, match=r"`controller.hybrid.switch_level` is the tube's time "
                                             r"share .* must be in \(0, 1\]; got 2.0"):
        load_scenario("paper-noise", {"controller.hybrid.switching": "random",
                                      "controller.hybrid.switch_level": 2.0})
    with pytest.raises(ParameterError, match=r"`disturbance.burst_on` must be in \(0, "
                                             r"burst_period = 5.0\]; got 6.0"):
        load_scenario("paper-noise", {"disturbance.burst_period": 5.0,
                                      "disturbance.burst_on": 6.0})
    with pytest.raises(ParameterError, match=r"`controller.hybrid.switching` must be one of"):
        load_scenario("paper-noise", {"controller.hybrid.switching": "coin"})


def test_burst_noise_is_on_only_in_its_bursts_and_equal_to_the_plain_noise_there():
    from hycosim.studies.builder import _noise
    from hycosim.studies.scenario import load_scenario

    d = load_scenario("paper-bursts").disturbance
    burst = _noise("n", d, seed=3)
    plain = _noise("p", replace(d, burst_period=0.0), seed=3)
    for k in range(1200):
        t = 0.01 * k
        burst.output(t)
        on = t >= 5.0 - 1e-12 and (t - 5.0 + 1e-12) % 5.0 < 1.0
        assert bool(np.any(burst.y["out"])) == on, t
        if on:  # the same stream, drawn only while on
            plain.output(t)
            assert np.array_equal(burst.y["out"], plain.y["out"])
