"""The linear MPC: against an independent QP, closed loop within the bounds, bad input, and the
fall-back of infeasible rows."""

from __future__ import annotations

import numpy as np
import pytest
import quadprog
from hycosim.automaton import ParameterError, ShapeError
from hycosim.components.control.mpc import FALLBACK, LinearMPC
from hycosim.components.control.tube import TubeMPC
from hycosim.components.quadrotor.attitude import attitude_error_model
from hycosim.components.quadrotor.plant import QuadrotorParams, torque_bounds

P = QuadrotorParams()
A, B = attitude_error_model(P.inertia, 0.01)
TAU = torque_bounds(P)
DU = np.array([0.3, 0.3, 0.03])
Q = np.diag([1000.0] * 3 + [10.0] * 3)
R = np.eye(3)


def _reference_u(mpc: LinearMPC, x, u_prev):
    """The same problem, built independently in the stacked-input form and solved by quadprog."""
    m, Np, Nc = mpc.m, mpc.Np, mpc.Nc
    # Decision: u_0..u_{Nc-1}; u_i = u_{Nc-1} for i >= Nc; du_i = u_i - u_{i-1}.
    def predict(Useq):
        xs, xk = [], x.copy()
        for i in range(Np):
            xk = A @ xk + B @ Useq[min(i, Nc - 1)]
            xs.append(xk)
        return xs
    nv = Nc * m
    # Build the quadratic by probing the (exactly quadratic) cost.
    def cost(z):
        U = z.reshape(Nc, m)
        xs = predict(U)
        J = sum(xk @ Q @ xk for xk in xs)
        prev = u_prev
        for i in range(Nc):
            J += (U[i] - prev) @ R @ (U[i] - prev)
            prev = U[i]
        return J
    z0 = np.zeros(nv)
    c0 = cost(z0)
    H = np.zeros((nv, nv))
    g = np.zeros(nv)
    E = np.eye(nv)
    for i in range(nv):
        g[i] = (cost(E[i]) - cost(-E[i])) / 2
        for j in range(i, nv):
            H[i, j] = H[j, i] = (cost(E[i] + E[j]) - cost(E[i]) - cost(E[j]) + c0)
    D = np.eye(nv) - np.eye(nv, k=-m)
    d0 = np.concatenate([u_prev, np.zeros(nv - m)])
    C = np.vstack([np.eye(nv), -np.eye(nv), D, -D]).T
    b = np.concatenate([np.tile(-TAU, Nc), np.tile(-TAU, Nc), np.tile(-DU, Nc) + d0,
                        -np.tile(DU, Nc) - d0])
    z = quadprog.solve_qp(H, -g, C, b, 0)[0]
    return z[:m]


@pytest.mark.parametrize("solver", ["daqp", "quadprog"])
def test_mpc_matches_an_independent_qp_on_random_instances(solver):
    rng = np.random.default_rng(0)
    mpc = LinearMPC(A, B, Np=8, Nc=5, Q=Q, R=R, u_min=-TAU, u_max=TAU, du_min=-DU, du_max=DU,
                    solver=solver)
    active = 0
    for _ in range(100):
        x = np.concatenate([rng.uniform(-0.4, 0.4, 3), rng.uniform(-2, 2, 3)])
        u_prev = rng.uniform(-0.5, 0.5, 3) * TAU
        u = mpc.solve(x, u_prev)
        active += mpc.stats.status == "optimal"
        assert np.allclose(u, _reference_u(mpc, x, u_prev), atol=1e-6)
    assert active >= 10  # several instances have active bounds


def test_closed_loop_from_20_deg_stays_in_bounds_and_converges():
    mpc = LinearMPC(A, B, Np=20, Nc=15, Q=Q, R=R, u_min=-TAU, u_max=TAU, du_min=-DU, du_max=DU)
    x = np.array([np.radians(20), -np.radians(20), np.radians(20), 0, 0, 0])
    u = np.zeros(3)
    for _ in range(500):
        un = mpc.solve(x, u)
        assert np.all(np.abs(un) <= TAU + 1e-9) and np.all(np.abs(un - u) <= DU + 1e-9)
        u = un
        x = A @ x + B @ u
    assert np.max(np.abs(x)) < 1e-6 and mpc.fallbacks == 0


def test_mpc_bad_input():
    with pytest.raises(ParameterError, match=r"`Nc` must be <= `Np` = 5; got 6"):
        LinearMPC(A, B, Np=5, Nc=6, Q=Q, R=R, u_min=-TAU, u_max=TAU, du_min=-DU, du_max=DU)
    with pytest.raises(ShapeError, match=r"`Q` must have shape \(6, 6\); got shape \(3, 3\)"):
        LinearMPC(A, B, Np=5, Nc=3, Q=np.eye(3), R=R, u_min=-TAU, u_max=TAU, du_min=-DU, du_max=DU)
    with pytest.raises(ParameterError, match=r"`R` must be positive definite"):
        LinearMPC(A, B, Np=5, Nc=3, Q=Q, R=0 * R, u_min=-TAU, u_max=TAU, du_min=-DU, du_max=DU)
    with pytest.raises(ParameterError, match=r"`u_min` must be <= `u_max`"):
        LinearMPC(A, B, Np=5, Nc=3, Q=Q, R=R, u_min=TAU, u_max=-TAU, du_min=-DU, du_max=DU)
    with pytest.raises(ParameterError, match=r"`du_min` must be <= 0 <= `du_max`"):
        LinearMPC(A, B, Np=5, Nc=3, Q=Q, R=R, u_min=-TAU, u_max=TAU, du_min=DU, du_max=DU)
    with pytest.raises(ParameterError, match=r"the tightened constraints are empty: W"):
        TubeMPC(A, B, Np=5, Nc=3, Q=Q, R=R, u_min=-TAU, u_max=TAU, du_min=-DU, du_max=DU,
                w_bar=np.full(6, 0.5))


def test_infeasible_rows_fall_back_to_the_shifted_plan_and_an_empty_box_is_refused():
    mpc = LinearMPC(A, B, Np=10, Nc=5, Q=Q, R=R, u_min=-TAU, u_max=TAU, du_min=-DU, du_max=DU)
    x = np.array([0.3, -0.2, 0.1, 0, 0, 0])
    u1 = mpc.solve(x, np.zeros(3))
    plan = mpc.plan.copy()
    # The public call refuses an empty box for the first increment (lo > hi) ...
    with pytest.raises(ParameterError, match=r"`du0_bounds` must be a box lo <= hi; got lo = "
                                             r"\[0.1, 0.1, 0.1\] and hi = \[-0.1, -0.1, -0.1\]"):
        mpc.solve(A @ x + B @ u1, u1, du0_bounds=(np.full(3, 0.1), np.full(3, -0.1)))
    # ... which the tube's rows can meet (e far outside Z): the QP is infeasible, the row
    # falls back to the shifted plan, counted as such.
    plans = plan[None].copy()
    U, status = mpc.solve_rows(mpc.stack(A @ x + B @ u1, u1)[None], plans,
                               (np.full((1, 3), 0.1), np.full((1, 3), -0.1)))
    assert status.tolist() == [FALLBACK]
    u2 = U[0]
    # The empty override cannot be met; the hard bounds on u and du still are.
    lo, hi = np.maximum(-DU, -TAU - u1), np.minimum(DU, TAU - u1)
    assert np.allclose(u2, u1 + np.clip(plan[3:6], lo, hi))
    assert np.all(np.abs(u2) <= TAU + 1e-12) and np.all(np.abs(u2 - u1) <= DU + 1e-12)
