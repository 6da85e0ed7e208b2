"""The offset-free tube MPC: a disturbance cancelled beyond the tightened bounds, a reference
tracked, and its block equal to the single design."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.components.control.tube import TubeMPC
from hycosim.components.quadrotor.attitude import attitude_error_model
from hycosim.components.quadrotor.plant import QuadrotorParams, torque_bounds

P = QuadrotorParams()


N_BAR = np.array([3.0, 3.0, 0.3])  # paper-fault's tube_noise_bound (rad/s^2)
W_BAR = np.concatenate([0.5 * 0.01 ** 2 * N_BAR, 0.01 * N_BAR])
DU = np.array([0.3, 0.3, 0.03])  # paper-fault's du_max


def _tube(**kw):
    A, B = attitude_error_model(P.inertia, 0.01)
    tau = torque_bounds(P)
    return A, B, TubeMPC(A, B, Np=20, Nc=15, Q=np.diag([1000.0] * 3 + [10.0] * 3),
                         R=np.eye(3), u_min=-tau, u_max=tau, du_min=-DU,
                         du_max=DU, w_bar=W_BAR,
                         Qk=np.diag([2000.0] * 3 + [20.0] * 3), Rk=0.05 * np.eye(3), **kw)


def test_the_offset_free_tube_cancels_a_disturbance_beyond_its_tightened_bounds():
    """x+ = A x + B (u + d) with a yaw torque disturbance larger than the nominal bound
    u_max - h_KZ but inside u_max: the target u_s = -d (full box) holds x at 0 and the
    applied input never leaves the bounds (the old design could not reach -d)."""
    A, B = attitude_error_model(P.inertia, 0.01)
    A, B, tube = _tube(E=B)
    d = np.array([0.0, 0.0, -0.9 * tube.u_max[2]])
    assert -d[2] > tube.nominal.u_max[2]  # beyond the tightened bound
    x, u = np.zeros(6), np.zeros(3)
    tube.start(x, u, d=d)
    us = []
    for _ in range(1500):
        u = tube.solve(x, u, d=d)  # the estimate is exact here
        us.append(u)
        x = A @ x + B @ (u + d)
    us = np.array(us)
    assert np.all(np.abs(us) <= tube.u_max + 1e-12)
    np.testing.assert_allclose(us[-1], -d, atol=1e-9)
    np.testing.assert_allclose(x, 0.0, atol=1e-9)
    assert tube.clipped == 0


def test_the_tube_tracks_a_reference_and_checks_its_inputs():
    A, B, tube = _tube(reference=True)
    r = np.array([0.02, -0.01, 0.05, 0, 0, 0])
    x, u = np.zeros(6), np.zeros(3)
    tube.start(x, u, r=r)
    for _ in range(1500):
        u = tube.solve(x, u, r=r)
        x = A @ x + B @ u
    np.testing.assert_allclose(x, r, atol=1e-9)
    with pytest.raises(ParameterError, match="`r` required"):
        tube.solve(x, u)


def test_the_tube_block_with_a_reference_and_an_estimate_equals_the_single_design():
    """TubeController(instances=3) with inputs r and d (numpy path: the kernel has no target)
    gives, row by row, what TubeMPC.solve gives for each instance alone."""
    from hycosim.components.control.blocks import TubeController

    A, B = attitude_error_model(P.inertia, 0.01)
    _, _, tube = _tube(E=B, reference=True)
    blk = TubeController("t", tube, instances=3, period=0.01)
    assert blk._lib is None and set(blk.inputs) == {"x", "r", "d"}
    rng = np.random.default_rng(3)
    R, D = rng.normal(0, 0.01, (3, 6)), rng.normal(0, 0.005, (3, 3))
    X, U = rng.normal(0, 0.01, (3, 6)), np.zeros((3, 3))
    singles = [_tube(E=B, reference=True)[2] for _ in range(3)]
    for s, x, u, r, d in zip(singles, X, U, R, D, strict=True):
        s.start(x, u, d=d, r=r)
    blk.initialize(0.0)
    Xs = X.copy()
    for _ in range(50):
        blk.u.update(x=Xs, r=R, d=D)
        blk.output(0.0)
        Ub = blk.y["u"].copy()
        for i, s in enumerate(singles):
            np.testing.assert_allclose(Ub[i], s.solve(Xs[i], U[i], d=D[i], r=R[i]),
                                       atol=1e-12)
        U = Ub
        Xs = Xs @ A.T + (U + D) @ B.T
