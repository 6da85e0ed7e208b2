"""MPC against an independent QP solver, tube invariance, the study's outputs."""

from __future__ import annotations

import numpy as np
import pytest
import quadprog
from hycosim.automaton import ParameterError, ShapeError
from hycosim.components.control.mpc import FALLBACK, LinearMPC
from hycosim.components.control.tube import TubeMPC, mrpi_outer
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


def test_run_is_deterministic_and_seeded(tmp_path):
    from hycosim.studies.scenario import load_scenario
    from hycosim.studies.simulation import simulate_scenario

    def summary(seed):
        sc = load_scenario("paper-noise", {"duration": 6.0, "seed": seed})
        s = simulate_scenario(sc)[1]
        s.pop("wall_time_s")
        s.pop("solver")
        return s

    a, b, c = summary(1), summary(1), summary(2)
    assert a == b and a["metrics"] != c["metrics"]
    assert a["metrics"]["constraint_violations"] == 0


def test_scenario_errors_name_the_key(tmp_path):
    from hycosim.studies.scenario import load_scenario

    bad = tmp_path / "bad.toml"
    bad.write_text("[controller]\nNpp = 3\n")
    with pytest.raises(ParameterError, match=r"unknown scenario key `controller.Npp`.*did you "
                                             r"mean 'mpc.Np'"):
        load_scenario(bad)
    bad.write_text("[controller.mpc]\nNc = 30\n")
    with pytest.raises(ParameterError, match=r"`controller.mpc.Nc` must be <= `controller.mpc.Np` "
                                             r"= 20"):
        load_scenario(bad)
    bad.write_text("duration = 'long'\n")
    with pytest.raises(ParameterError, match=r"`duration` must be of type float; got 'long'"):
        load_scenario(bad)
    bad.write_text("duration = -1\n")
    with pytest.raises(ParameterError, match=r"`duration` must be > 0; got -1"):
        load_scenario(bad)
    bad.write_text("[formation]\ntopology = 'line'\nleaders = [3]\nagents = 4\n"
                   "[[fault]]\nagent = 0\n")
    load_scenario(bad)  # a line with the leader at the end is fine
    split = tmp_path / "split.csv"
    split.write_text("0,1,0,0\n1,0,0,0\n0,0,0,1\n0,0,1,0\n")
    bad.write_text(f"[formation]\ntopology = '{split}'\n")
    with pytest.raises(ParameterError, match=r"`formation.topology`: .*no leader reaches "
                                             r"agent\(s\) \[2, 3\]"):
        load_scenario(bad)
    with pytest.raises(ParameterError, match=r"neither a built-in scenario .*nor an existing "
                                             r"file"):
        load_scenario(tmp_path / "missing.toml")
    with pytest.raises(ParameterError, match=r"neither a built-in scenario .*did you mean "
                                             r"'paper-noise'"):
        load_scenario("paper-nose")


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


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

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
