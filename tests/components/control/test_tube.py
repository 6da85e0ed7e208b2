"""The tube MPC: the mRPI set of Rakovic (2005), the closed loop within the hard bounds, W
keeping the deviation in Z, and the fall-back of an infeasible tightened problem."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.components.control.blocks import TubeController
from hycosim.components.control.tube import TubeMPC, mrpi_outer
from hycosim.components.quadrotor.attitude import attitude_error_model
from hycosim.components.quadrotor.plant import QuadrotorParams, torque_bounds
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

P = QuadrotorParams()
A, B = attitude_error_model(P.inertia, 0.01)
TAU = torque_bounds(P)
DU = np.array([0.3, 0.3, 0.03])
Q = np.diag([1000.0] * 3 + [10.0] * 3)
R = np.eye(3)


def test_mrpi_of_rakovic_2005_example_is_invariant():
    """Rakovic, Kerrigan, Kouramas, Mayne (2005), "Invariant approximations of the minimal
    robust positively invariant set", IEEE TAC 50(3):406-410, numerical example of eq. (15):
    A = [[1, 1], [0, 1]], B = [1, 1]', K = -[1.17, 1.03], W = {|w|_inf <= 1}, eps = 5e-5.
    We reproduce the published s and alpha, the stopping rule of Algorithm 1 recomputed from
    matrix powers, and the defining property A_K Z + W inside Z (support functions)."""
    Ae, Be = np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[1.0], [1.0]])
    AK = Ae + Be @ -np.array([[1.17, 1.03]])
    eps = 5e-5
    Z = mrpi_outer(AK, np.ones(2), eps=eps)
    # The stopping rule of the paper's Algorithm 1, recomputed directly from matrix powers:
    # s is the first with alpha(s) <= eps / (eps + M(s)).
    def alpha_M(s):
        Ps = [np.linalg.matrix_power(AK, i) for i in range(s + 1)]
        return np.max(np.abs(Ps[s]).sum(axis=1)), np.max(sum(np.abs(Ps[i]).sum(axis=1)
                                                              for i in range(s)))
    a, M = alpha_M(Z.s)
    assert Z.alpha == pytest.approx(a) and a <= eps / (eps + M)
    a9, M9 = alpha_M(Z.s - 1)
    assert a9 > eps / (eps + M9)
    # Published: with s = 10, alpha ~ 1.9e-5 (the paper's numerical example of eq. (15); the
    # value is also reproduced in the Polyhedra.jl documentation of this example).
    assert Z.s == 10 and Z.alpha == pytest.approx(1.9e-5, abs=0.05e-5)
    th = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    dirs = np.stack([np.cos(th), np.sin(th)], axis=1)
    lhs = Z.support(dirs @ AK) + np.abs(dirs).sum(axis=1)
    assert np.all(lhs <= Z.support(dirs) + 1e-9)


def test_tube_closed_loop_never_leaves_the_hard_bounds():
    n_bar = np.array([3.0, 3.0, 0.3])
    w_bar = np.concatenate([0.5e-4 * n_bar, 0.01 * n_bar])
    tube = TubeMPC(A, B, Np=20, Nc=15, Q=Q, R=R, u_min=-TAU, u_max=TAU, du_min=-DU, du_max=DU,
                   w_bar=w_bar,
                   Qk=np.diag([2000.0] * 3 + [20.0] * 3), Rk=0.05 * np.eye(3))
    rng = np.random.default_rng(2)
    x = np.array([0.05, -0.05, 0.02, 0, 0, 0])
    u = np.zeros(3)
    tube.start(x, u)
    for k in range(10_000):
        un = tube.solve(x, u)
        assert np.all(np.abs(un) <= TAU + 1e-9) and np.all(np.abs(un - u) <= DU + 1e-9), k
        u = un
        w = w_bar * (rng.integers(0, 2, 6) * 2 - 1) if k % 2 else rng.uniform(-w_bar, w_bar)
        x = A @ x + B @ u + w
        assert tube.Z.contains(x - tube.z)

_TUBE = TubeMPC(A, B, Np=20, Nc=15, Q=Q, R=R, u_min=-TAU, u_max=TAU, du_min=-DU, du_max=DU,
                w_bar=np.concatenate([0.5e-4 * np.array([3.0, 3.0, 0.3]),
                                      0.01 * np.array([3.0, 3.0, 0.3])]),
                Qk=np.diag([2000.0] * 3 + [20.0] * 3), Rk=0.05 * np.eye(3))
_DIRS = np.vstack([np.eye(6), -np.eye(6), np.random.default_rng(0).normal(size=(200, 6))])
_HZ = _TUBE.Z.support(_DIRS)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.lists(st.floats(-1, 1), min_size=6, max_size=6), min_size=1, max_size=300),
       st.booleans())
def test_disturbances_in_W_keep_the_deviation_in_Z(seq, vertices):
    """e+ = A_K e + w from e = 0: every a'e <= h_Z(a) for axis and random directions."""
    e = np.zeros(6)
    for w in np.array(seq):
        w = np.sign(w) * _TUBE.w_bar if vertices else w * _TUBE.w_bar
        e = _TUBE.AK @ e + w
        assert np.all(_DIRS @ e <= _HZ + 1e-12)


def _model(dt=0.1):
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt ** 2], [dt]])
    return A, B


def test_a_tube_fallback_names_an_infeasible_tightened_problem():
    A, B = _model()
    tube = TubeMPC(A, B, Np=10, Nc=4, Q=np.eye(2), R=0.1 * np.eye(1), u_min=[-1.0],
                   u_max=[1.0], du_min=[-0.2], du_max=[0.2], w_bar=[1e-4, 1e-3])
    blk = TubeController("t", tube, instances=2, kernel="numpy")
    X, U_prev = np.array([[0.0, 0.0], [50.0, 0.0]]), np.zeros((2, 1))
    empty = blk._tightened_empty(X, U_prev, np.zeros((2, 2)), np.zeros((2, 1)))
    assert empty.tolist() == [False, True]  # x far from z: no nominal move keeps u inside
