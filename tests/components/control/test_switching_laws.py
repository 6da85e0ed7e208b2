"""Switching laws: the constraint, disturbance and random-share guards."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.components.control.blocks import MPCController
from hycosim.components.control.mpc import LinearMPC
from hycosim.components.control.switching_laws import (
    ConstraintActivityGuard,
    DisturbanceGuard,
    RandomShareGuard,
)


def _model(dt=0.1):
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt ** 2], [dt]])
    return A, B


def _mpc(A, B):
    return LinearMPC(A, B, Np=10, Nc=4, Q=np.eye(2), R=0.1 * np.eye(1), u_min=-1.0,
                     u_max=1.0, du_min=-0.2, du_max=0.2)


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
