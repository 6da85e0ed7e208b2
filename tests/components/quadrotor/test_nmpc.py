"""The Gauss-Newton NMPC: cost decrease with Armijo, equal to the QP without gyroscopic terms."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.components.control.mpc import LinearMPC
from hycosim.components.quadrotor.attitude import attitude_error_model
from hycosim.components.quadrotor.plant import QuadrotorParams, torque_bounds

P = QuadrotorParams()
TAU = torque_bounds(P)
DU = np.array([0.3, 0.3, 0.03])
Q = np.diag([1000.0] * 3 + [10.0] * 3)
R = np.eye(3)


# -- Gauss-Newton NMPC --------------------------------------------------------------------------
def _gn(inertia, **kw):
    from hycosim.components.quadrotor.nmpc import GaussNewtonMPC
    return GaussNewtonMPC(inertia, 0.01, 20, 15, Q, R, -TAU, TAU, -DU, DU, **kw)


def test_gauss_newton_cost_decreases_and_armijo_holds():
    gn = _gn(P.inertia, c1=1e-4)
    rng = np.random.default_rng(4)
    for _ in range(5):
        x = np.concatenate([rng.uniform(-0.3, 0.3, 3), rng.uniform(-3, 3, 3)])
        u = gn.solve(x, np.zeros(3))
        h = np.array(gn.history)
        assert np.all(np.diff(h) <= 1e-12 * h[0]) and gn.iterations >= 1
        assert all(gn.armijo_ok)
        assert np.all(np.abs(u) <= TAU + 1e-9) and np.all(np.abs(u) <= DU + 1e-9)


def test_gauss_newton_equals_the_qp_when_gyroscopic_terms_vanish():
    """Equal inertias cancel (Iy - Iz) q r etc.: the model is linear, one GN step is exact."""
    I = np.full(3, 0.03)
    gn = _gn(I)
    A3, B3 = attitude_error_model(I, 0.01)
    lin = LinearMPC(A3, B3, Np=20, Nc=15, Q=Q, R=R, u_min=-TAU, u_max=TAU, du_min=-DU, du_max=DU)
    rng = np.random.default_rng(5)
    for _ in range(10):
        x = np.concatenate([rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.5, 0.5, 3)])
        u0 = rng.uniform(-0.2, 0.2, 3) * TAU
        assert np.allclose(gn.solve(x, u0), lin.solve(x, u0), atol=1e-6)
        assert gn.cost(x, u0, gn._plan) == pytest.approx(lin.cost(x, u0, lin.plan), rel=1e-6)


def test_fixed_paper_step_converges_slower_but_descends():
    gn = _gn(P.inertia, alpha=0.2)
    gn.solve(np.array([0.2, -0.1, 0.05, 1.0, 0.5, 2.0]), np.zeros(3))
    h = np.array(gn.history)
    assert len(h) > 3 and np.all(np.diff(h) < 0)
