"""State and output bounds in LinearMPC (hard, and soft with an exact l1 penalty) and in
TubeMPC (hard, tightened by the mRPI set): against cvxpy on random instances, the exact
penalty property, the tube's constraint satisfaction under w in W, and the error paths."""

from __future__ import annotations

import functools
import itertools

import numpy as np
import pytest
from hycosim.automaton import ParameterError, ShapeError
from hycosim.components.control.blocks import MPCController, TubeController
from hycosim.components.control.compiled import fits
from hycosim.components.control.mpc import LinearMPC, output_rows
from hycosim.components.control.tube import TubeMPC

cp = pytest.importorskip("cvxpy")

N_, M_, NP, NC = 4, 2, 6, 4
Y_BOUND = 0.8


def _instance(seed: int, **kw):
    """A random stable-ish (A, B), weights, state and output bounds, a state and input."""
    rng = np.random.default_rng(seed)
    A = np.eye(N_) + 0.1 * rng.standard_normal((N_, N_))
    B = 0.2 * rng.standard_normal((N_, M_))
    Q = np.diag(rng.uniform(0.5, 2, N_))
    R = np.diag(rng.uniform(0.1, 1, M_))
    xmax = rng.uniform(0.3, 1.0, N_)
    C, D = rng.standard_normal((1, N_)), rng.standard_normal((1, M_))
    mpc = LinearMPC(A, B, Np=NP, Nc=NC, Q=Q, R=R, u_min=-1, u_max=1, du_min=-0.5, du_max=0.5,
                    x_min=-xmax, x_max=xmax, C=C, D=D, y_min=[-Y_BOUND], y_max=[Y_BOUND], **kw)
    x = rng.uniform(-0.9, 0.9, N_) * xmax
    u_prev = rng.uniform(-0.5, 0.5, M_)
    return mpc, (A, B, Q, R, xmax, C, D), x, u_prev


def _cvx(data, x0, u_prev, rho=None):
    """The same problem written directly from the dynamics (states as expressions) and
    solved by cvxpy/Clarabel: its status, the increments dU and the output bounds' largest
    multiplier. With ``rho`` the bounds are softened by one slack per bound row and step."""
    A, B, Q, R, xmax, C, D = data
    dU = cp.Variable((NC, M_))
    U, u = [], u_prev
    for i in range(NP):
        u = u + dU[i] if i < NC else u
        U.append(u)
    rows = []  # (expression, bound): |expr| <= bound
    rows.append(((C @ x0 + D @ U[0])[0], Y_BOUND))
    cost, x = 0, x0
    for i in range(NP):
        x = A @ x + B @ U[i]
        cost += cp.quad_form(x, Q)
        rows += [(x[j], xmax[j]) for j in range(N_)]
        rows.append(((C @ x + D @ U[min(i + 1, NC - 1)])[0], Y_BOUND))
    cost += sum(cp.quad_form(dU[i], R) for i in range(NC))
    hard = [U[i] <= 1 for i in range(NC)] + [U[i] >= -1 for i in range(NC)] + \
        [dU <= 0.5, dU >= -0.5]
    s = cp.Variable(len(rows), nonneg=True) if rho else None
    out = []
    for k, (e, b) in enumerate(rows):
        slack = s[k] if rho else 0
        out += [e <= b + slack, e >= -b - slack]
    prob = cp.Problem(cp.Minimize(cost + (rho * cp.sum(s) if rho else 0)), hard + out)
    prob.solve(solver=cp.CLARABEL)
    if prob.status != "optimal":
        return prob.status, None, None
    lam = max(float(np.max(np.abs(c.dual_value))) for c in out)
    return prob.status, dU.value.ravel(), lam


@functools.lru_cache(maxsize=None)
def _reference(seed: int, rho: float | None = None):
    """:func:`_cvx` of instance ``seed`` (shared by the solvers' tests: cvxpy is slow)."""
    _, data, x, u_prev = _instance(seed)
    return _cvx(data, x, u_prev, rho)


@pytest.mark.parametrize("solver", ["daqp", "quadprog"])
def test_hard_bounds_match_cvxpy_on_random_instances(solver):
    feasible = infeasible = 0
    for seed in range(30):
        mpc, data, x, u_prev = _instance(seed, solver=solver)
        status, dU, _ = _reference(seed)
        mpc.solve(x, u_prev)
        if status == "optimal":
            feasible += 1
            np.testing.assert_allclose(mpc.plan, dU, atol=2e-5)
            assert mpc.stats.status in ("optimal", "unconstrained")
        else:  # the hard problem has no solution: the fallback, inside the input bounds
            infeasible += 1
            assert mpc.stats.status == "fallback"
    assert feasible >= 10 and infeasible >= 3  # both kinds were exercised


@pytest.mark.parametrize("solver", ["daqp", "quadprog"])
def test_soft_bounds_are_exact_above_the_largest_multiplier(solver):
    """rho > ||lambda*||_inf: the soft QP (solved by the QP solver itself, and through the
    solve path) returns the hard solution; rho = ||lambda*|| / 2: it does not."""
    checked = 0
    for seed in range(30):
        mpc, data, x, u_prev = _instance(seed)
        status, dU, lam = _reference(seed)
        if status != "optimal" or lam < 1e-6:
            continue
        checked += 1
        for factor, exact in ((1.05, True), (0.5, False)):
            soft = _instance(seed, soft=True, penalty=factor * lam, solver=solver)[0]
            soft.solve(x, u_prev)  # the solve path
            z = soft.stack(x, u_prev)
            direct, status_code = soft._qp(z, np.zeros(NC * M_), None)  # DAQP on [dU; s]
            if exact:
                np.testing.assert_allclose(soft.plan, dU, atol=2e-5)
                np.testing.assert_allclose(direct, dU, atol=2e-5)
                assert len(soft.softened) == 0
            else:
                assert np.max(np.abs(soft.plan - dU)) > 1e-3
                assert list(soft.softened) == [0]
                # and it is the soft problem's own solution (cvxpy's, to the tiny
                # quadratic weight of the slacks)
                _, dU_soft, _ = _reference(seed, factor * lam)
                np.testing.assert_allclose(soft.plan, dU_soft, atol=1e-4)
    assert checked >= 8


@pytest.mark.parametrize("solver", ["daqp", "quadprog"])
def test_soft_bounds_stay_feasible_where_the_hard_ones_are_not(solver):
    checked = 0
    for seed in range(30):
        mpc, data, x, u_prev = _instance(seed)
        if _reference(seed)[0] == "optimal":
            continue
        checked += 1
        soft = _instance(seed, soft=True, penalty=10.0, solver=solver)[0]
        soft.solve(x, u_prev)
        assert soft.stats.status == "optimal" and list(soft.softened) == [0]
        _, dU_soft, _ = _reference(seed, 10.0)
        np.testing.assert_allclose(soft.plan, dU_soft, atol=2e-5)
        # the input bounds stay hard
        u = u_prev + np.cumsum(soft.plan.reshape(NC, M_), axis=0)
        assert np.all(np.abs(u) <= 1 + 1e-9) and np.all(np.abs(soft.plan) <= 0.5 + 1e-9)
    assert checked >= 3


def test_default_penalty_rule():
    """rho = max_j 100 w_j / (g_j' H^-1 g_j) over the bound rows (docstring of
    default_penalty), recomputed here from the condensed rows."""
    soft = _instance(0, soft=True)[0]
    Hinv = np.linalg.inv(soft.H)
    g = np.array([gj @ Hinv @ gj for gj in soft._Gy])
    w = soft._yhi - soft._ylo
    assert soft.penalty == pytest.approx(np.max(100 * w / g), rel=1e-12)


def test_bounds_rows_and_horizon_layout():
    """State bounds bound x_{k+1..k+Np}; an output with a D also y_k (the first move)."""
    mpc = _instance(0)[0]
    assert mpc.p == N_ + 1
    assert len(mpc._ylo) == NP * (N_ + 1) + 1
    assert mpc.n_bounds == 2 * NC * M_ + NP * (N_ + 1) + 1
    Cy, Dy, lo, hi = output_rows(3, 1, x_min=[-1, -np.inf, -2], x_max=[1, np.inf, np.inf])
    assert Cy.shape == (2, 3) and (lo == [-1, -2]).all() and hi[1] > 1e19


def _double_integrator(dt=0.1, share=0.3):
    A = np.array([[1, dt], [0, 1]])
    B = np.array([[0.5 * dt ** 2], [dt]])
    w_bar = share * np.array([0.5 * dt ** 2, dt])
    kw = dict(Np=15, Nc=10, Q=np.diag([10.0, 1.0]), R=0.1 * np.eye(1), u_min=[-1.0],
              u_max=[1.0], du_min=[-1.0], du_max=[1.0])
    return A, B, w_bar, kw


def test_tube_tightening_is_the_support_of_z_by_vertex_enumeration():
    A, B, w_bar, kw = _double_integrator()
    C = np.array([[1.0, 0.5]])
    D = np.array([[0.2]])
    tube = TubeMPC(A, B, **kw, w_bar=w_bar, x_min=[-0.5, -0.6], x_max=[0.5, 0.6], C=C, D=D,
                   y_min=[-0.7], y_max=[0.7], Qk=np.diag([50.0, 5.0]), Rk=0.1 * np.eye(1))
    Z = tube.Z
    verts = np.array(list(itertools.product([-1, 1], repeat=2))) * w_bar
    AK = tube.AK
    for row, a in enumerate([np.eye(2)[0], np.eye(2)[1], (C + D @ tube.K)[0]]):
        # h_Z(a) = (1 - alpha)^-1 sum_{i<s} max over W's vertices of a' A_K^i w
        h = sum(np.max(verts @ np.linalg.matrix_power(AK, i).T @ a) for i in range(Z.s))
        assert tube.y_margin[row] == pytest.approx(h / (1 - Z.alpha), rel=1e-12)
    nom = tube.nominal
    np.testing.assert_allclose(nom.y_hi, [0.5, 0.6, 0.7] - tube.y_margin, rtol=1e-12)
    np.testing.assert_allclose(nom.y_lo, -(np.array([0.5, 0.6, 0.7]) - tube.y_margin),
                               rtol=1e-12)


@pytest.mark.parametrize("kind", ["vertex", "random"])
def test_tube_keeps_the_true_state_in_x_for_every_w_in_w(kind):
    """Recursive feasibility and constraint satisfaction, checked (not proved: no
    terminal set): from every start whose tightened problem is feasible, 300 steps of
    w in W (switching vertices at random phase and rate, or uniform) keep x in X with
    no fallback and no projection."""
    A, B, w_bar, kw = _double_integrator()
    xb = np.array([0.5, 0.6])
    tube = TubeMPC(A, B, **kw, w_bar=w_bar, x_min=-xb, x_max=xb, Qk=np.diag([50.0, 5.0]),
                   Rk=0.1 * np.eye(1))
    rng = np.random.default_rng(3)
    runs = 0
    for trial in range(24):
        x = rng.uniform(-0.9, 0.9, 2) * (xb - tube.y_margin)
        u = np.zeros(1)
        tube.start(x, u)
        tube.nominal.reset()
        tube.clipped = 0
        u = tube.solve(x, u)
        if tube.nominal.fallbacks:  # not a feasible start: outside the property's scope
            continue
        runs += 1
        f, phase = rng.uniform(0.1, 2.0), rng.uniform(0, 2 * np.pi)
        for k in range(300):
            if kind == "vertex":
                w = np.sign(np.sin(2 * np.pi * f * k * 0.1 + phase)) * w_bar
            else:
                w = rng.uniform(-1, 1, 2) * w_bar
            x = A @ x + B @ u + w
            assert np.all(np.abs(x) <= xb + 1e-9), (trial, k, x)
            u = tube.solve(x, u)
        assert tube.nominal.fallbacks == 0 and tube.clipped == 0
    assert runs >= 12


def test_a_fixed_mpc_on_the_bound_loses_it_under_a_vertex_w_the_tube_keeps():
    """Bounds that exclude the origin the cost pulls to: the MPC settles on the bound
    (x_1 = -0.1) and a worst-case w (a vertex of W pushing outwards, switching sign at
    random) takes the true state out; the tube settles inside by its margin and keeps
    it in. The MPC is softened (it stays feasible), the tube hard."""
    A, B, w_bar, kw = _double_integrator()
    lo, hi = np.array([-0.5, -0.6]), np.array([-0.1, 0.6])
    mpc = LinearMPC(A, B, **kw, x_min=lo, x_max=hi, soft=True)
    tube = TubeMPC(A, B, **kw, w_bar=w_bar, x_min=lo, x_max=hi, Qk=np.diag([50.0, 5.0]),
                   Rk=0.1 * np.eye(1))
    rng = np.random.default_rng(5)
    signs = np.where(rng.random(300) < 0.7, 1.0, -1.0)  # mostly outwards
    viol = {}
    for name, ctrl in (("mpc", mpc), ("tube", tube)):
        x, u = np.array([-0.3, 0.0]), np.zeros(1)
        if name == "tube":
            tube.start(x, u)
        viol[name] = 0
        for k in range(300):
            u = ctrl.solve(x, u)
            x = A @ x + B @ u + signs[k] * w_bar
            viol[name] += int(np.any((x > hi + 1e-9) | (x < lo - 1e-9)))
    assert viol["mpc"] > 50 and viol["tube"] == 0, viol
    assert tube.nominal.fallbacks == 0 and tube.clipped == 0


def test_only_the_tube_kernel_refuses_designs_with_state_bounds():
    # the MPC's box test and batched QP hold them (tests/components/control/
    # test_compiled_bounds.py checks them against numpy and cvxpy); the tube's step not
    mpc = _instance(0)[0]
    assert fits(mpc) and not fits(mpc, tube=True)
    assert mpc.kernel_arrays.nv == mpc.n_bounds and mpc.kernel_arrays.nd == NC * M_
    block = MPCController("c", mpc, instances=3, period=None, kernel="auto")
    assert block.active.shape == (3, mpc.n_bounds)
    A, B, w_bar, kw = _double_integrator()
    tube = TubeMPC(A, B, **kw, w_bar=w_bar, x_min=[-0.5, -0.6], x_max=[0.5, 0.6])
    tb = TubeController("t", tube, instances=2)
    assert tb._lib is None and tube._lone() is False


def test_error_paths():
    A, B, w_bar, kw = _double_integrator()
    with pytest.raises(ShapeError, match=r"`x_min` must have shape \(2,\); got shape \(3,\)"):
        LinearMPC(A, B, **kw, x_min=[-1, -1, -1])
    with pytest.raises(ParameterError, match="`x_min` must be < `x_max`"):
        LinearMPC(A, B, **kw, x_min=[-1, 1], x_max=[1, 1])
    with pytest.raises(ParameterError, match="`x_max` must hold numbers or \\+inf"):
        LinearMPC(A, B, **kw, x_max=[np.nan, 1])
    with pytest.raises(ParameterError, match="`y_min` must hold numbers or -inf"):
        LinearMPC(A, B, **kw, C=[[1, 0]], y_min=[np.inf])
    with pytest.raises(ParameterError, match="`soft` needs state or output bounds"):
        LinearMPC(A, B, **kw, soft=True)
    with pytest.raises(ParameterError, match="`y_min`/`y_max` need an output map"):
        LinearMPC(A, B, **kw, y_max=[1.0])
    with pytest.raises(ShapeError, match=r"`D` must have shape \(2, 1\) like `C`"):
        LinearMPC(A, B, **kw, C=np.eye(2), D=[[1.0]], y_max=[1, 1])
    with pytest.raises(ParameterError, match="`penalty` must be"):
        LinearMPC(A, B, **kw, x_max=[1, 1], soft=True, penalty=-1.0)
    with pytest.raises(ParameterError, match=r"tightened state/output constraints are empty: "
                                             r"W \(w_bar = .*\) with K = .* bound row 0"):
        TubeMPC(A, B, **kw, w_bar=w_bar, x_min=[-0.01, -1], x_max=[0.01, 1])
    with pytest.raises(ParameterError, match="state/output bounds need a tube without a target"):
        TubeMPC(A, B, **kw, w_bar=w_bar, x_max=[1, 1], reference=True)


def test_the_mpc_block_logs_and_counts_softened_plans():
    """A fleet MPC block on a soft design: the rows whose hard problem is infeasible are
    logged as "softened" (and counted by the run's solver_counts); the others are not."""
    from hycosim.studies.builder import solver_counts

    mpc, data, _, _ = _instance(0, soft=True, penalty=10.0)
    xmax = data[4]
    block = MPCController("c", mpc, instances=4)
    block.initialize(0.0)
    # two states well inside the state bounds, two far outside them
    X = np.array([0.05 * xmax, -0.05 * xmax, 3.0 * xmax, -3.0 * xmax])
    U = np.zeros((4, M_))
    block.u["x"] = X
    block.u_prev[:] = U
    out = block._k.control(0.0, slice(None))
    assert out.shape == (4, M_)
    rows = {i for _, i, cause in block.events if cause == "softened"}
    expect = {i for i in range(4) if _hard_infeasible(mpc, X[i], U[i])}
    assert rows == expect and 0 < len(expect) < 4  # both kinds of row
    assert solver_counts([block])["softened"] == len(expect)


def _hard_infeasible(mpc: LinearMPC, x, u_prev) -> bool:
    """Whether the hard problem of ``mpc``'s bounds has no solution at (x, u_prev) (a hard
    copy of the design, solved by its QP solver)."""
    hard = LinearMPC(mpc.A, mpc.B, Np=mpc.Np, Nc=mpc.Nc, Q=mpc.Q, R=mpc.R, u_min=mpc.u_min,
                     u_max=mpc.u_max, du_min=mpc.du_min, du_max=mpc.du_max, C=mpc.Cy,
                     D=mpc.Dy, y_min=mpc.y_lo, y_max=mpc.y_hi)
    hard.solve(x, u_prev)
    return hard.stats.status == "fallback"
