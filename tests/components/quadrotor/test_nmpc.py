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


# -- the batched form ---------------------------------------------------------------------------
def _starts(rng, k, big: bool):
    """k attitude errors: small (every bound inactive) or large (the boxes bind)."""
    scale = [0.3] * 3 + [3.0] * 3 if big else [1e-4] * 3 + [1e-3] * 3
    return rng.uniform(-1, 1, (k, 6)) * np.array(scale)


@pytest.mark.parametrize("Np, Nc", [(20, 15), (30, 4)])   # the Riccati and the condensed step
@pytest.mark.parametrize("big", [False, True])
@pytest.mark.parametrize("alpha", [None, 0.2])
def test_solve_rows_is_solve_agent_by_agent(Np, Nc, big, alpha):
    """Equal to the reference to 1e-6 N m: its Jacobian is central differences, ours
    the exact RK4 derivative (the next test holds them to 1e-7 of the largest entry)."""
    from hycosim.components.quadrotor.nmpc import RICCATI_NC, GaussNewtonMPC

    assert (Nc > RICCATI_NC) == (Nc == 15)
    rng = np.random.default_rng(Nc + 2 * big)
    k = 12
    X, U0 = _starts(rng, k, big), rng.uniform(-0.5, 0.5, (k, 3)) * TAU * (1.0 if big else 0.01)
    kw = {"max_iter": 8} if alpha else {}
    gn = GaussNewtonMPC(P.inertia, 0.01, Np, Nc, Q, R, -TAU, TAU, -DU, DU, alpha=alpha, **kw)
    plans = rng.normal(0.0, 1e-3, (k, Nc * 3))
    warm = plans.copy()
    U, status, iters = gn.solve_rows(X, U0, plans)
    for i in range(k):
        ref = GaussNewtonMPC(P.inertia, 0.01, Np, Nc, Q, R, -TAU, TAU, -DU, DU, alpha=alpha,
                             **kw)
        ref._plan = warm[i].copy()
        assert np.allclose(U[i], ref.solve(X[i], U0[i]), atol=1e-6, rtol=0)
        assert np.allclose(plans[i], ref._plan, atol=1e-6, rtol=0)
        assert abs(int(iters[i]) - ref.iterations) <= 1  # (a stop at tol may fall either way)
    assert np.all(np.abs(U) <= TAU + 1e-9) and np.all(np.abs(U - U0) <= DU + 1e-9)
    assert (status > 0).any() == big  # small errors: every step was the unconstrained one


def test_the_jacobian_is_the_exact_derivative_of_the_rk4_rollout():
    from hycosim.components.quadrotor.nmpc import GaussNewtonMPC

    gn = GaussNewtonMPC(P.inertia, 0.01, 12, 5, Q, R, -TAU, TAU, -DU, DU)
    rng = np.random.default_rng(7)
    X, U0 = _starts(rng, 3, True), np.zeros((3, 3))
    dU = rng.normal(0.0, 0.05, (3, 15))
    r, f, V = gn._rollout(X, U0, dU, gn.rows(3))
    J = gn._jacobians(V, gn.rows(3))
    one = gn.rows(1)
    for i in range(3):
        assert np.allclose(r[i], gn.residuals(X[i], U0[i], dU[i]), atol=1e-13, rtol=0)
        e = 1e-6
        fd = np.stack([(gn._rollout(X[i:i + 1], U0[i:i + 1], dU[i:i + 1] + e * d, one)[0][0]
                        - gn._rollout(X[i:i + 1], U0[i:i + 1], dU[i:i + 1] - e * d, one)[0][0])
                       / (2 * e) for d in np.eye(15)], axis=1)
        assert np.allclose(J[i], fd, atol=1e-7 * np.abs(fd).max(), rtol=0)


def test_the_riccati_step_solves_the_normal_equations():
    from hycosim.components.quadrotor.nmpc import GaussNewtonMPC

    for Nc in (3, 15):
        gn = GaussNewtonMPC(P.inertia, 0.01, 25, Nc, Q, R, -TAU, TAU, -DU, DU)
        rng = np.random.default_rng(Nc)
        X, U0 = _starts(rng, 6, True), rng.uniform(-0.3, 0.3, (6, 3)) * TAU
        W = gn.rows(6)
        r, _, V = gn._rollout(X, U0, rng.normal(0.0, 0.01, (6, Nc * 3)), W)
        p, slope = gn._gn_steps(V, r, W)
        g, H = gn._normal_equations(V, r, np.zeros((Nc * 3, Nc * 3)), W)
        ref = -np.linalg.solve(H, g[..., None])[..., 0]
        # H is J'J (its condition squared): the steps agree to what it leaves, 1e-6
        assert np.allclose(p, ref, atol=1e-6 * np.abs(ref).max(), rtol=0)
        grad = (H @ p[..., None])[..., 0] + g  # the normal equations' residual at p
        assert np.all(np.linalg.norm(grad, axis=1) <= 1e-9 * np.linalg.norm(g, axis=1))
        assert np.allclose(slope, np.einsum("ij,ij->i", g, ref), rtol=1e-9, atol=0)




def test_the_fleet_block_is_the_reference_in_closed_loop():
    """Five agents of the RK4 model, each under its own reference solver, 40 steps with
    noise on the rates: the block's inputs are theirs to 1e-6."""
    from hycosim.components.quadrotor.nmpc import GaussNewtonMPC, NMPCController

    gn = GaussNewtonMPC(P.inertia, 0.01, 20, 15, Q, R, -TAU, TAU, -DU, DU)
    N = 5
    blk = NMPCController("nmpc", gn, instances=N, period=0.01)
    blk.initialize(0.0)
    refs = [GaussNewtonMPC(P.inertia, 0.01, 20, 15, Q, R, -TAU, TAU, -DU, DU) for _ in range(N)]
    rng = np.random.default_rng(3)
    X = _starts(rng, N, True)
    u_ref = np.zeros((N, 3))
    for step in range(40):
        blk.u["x"] = X.copy()
        blk.output(0.01 * step)
        U = blk.y["u"].copy()
        for i in range(N):
            u_ref[i] = refs[i].solve(X[i], u_ref[i])
        assert np.allclose(U, u_ref, atol=1e-6, rtol=0), step
        X = np.array([gn.step(X[i], U[i]) for i in range(N)])
        X[:, 3:] += rng.normal(0.0, 0.01, (N, 3))
    assert blk.counts.sum() == 40 * N and blk.counts[:, 1].sum() > 0  # the bounds did bind
    assert blk.iterations.sum() >= 40 * N * 0.5


@pytest.mark.parametrize("Nc", [15, 6])  # stacked on the Riccati step, on the condensed one
def test_tuning_groups_get_what_their_own_block_gives_and_state_round_trips(Nc):
    """Groups of other horizons, weights and caps in one stacked call: each gets what
    its own block gives, to 1e-9 N m (rounding; the bounds bind)."""
    from hycosim.components.quadrotor.nmpc import GaussNewtonMPC, NMPCController

    a = GaussNewtonMPC(P.inertia, 0.01, 20, Nc, Q, R, -TAU, TAU, -DU, DU)
    b = GaussNewtonMPC(P.inertia, 0.01, 12, 3, 4 * Q, R, -TAU, TAU, -DU, DU, max_iter=2)
    both = NMPCController("both", [a, b], instances=5, period=0.01, groups=[2, 3])
    assert both._stack is not None
    # groups of STACK_ROWS rows or more are solved group by group (the padding costs more)
    big = NMPCController("big", [a, b], instances=32, period=0.01, groups=[16, 16])
    assert big._stack is None
    alone = [NMPCController("a", a, instances=2, period=0.01),
             NMPCController("b", b, instances=3, period=0.01)]
    X = _starts(np.random.default_rng(9), 5, True)
    for blk in (both, *alone):
        blk.initialize(0.0)
    saved, xs = None, []
    for step in range(6):
        if step == 3:
            saved = both.get_state()
        xs.append(X)
        both.u["x"] = X
        both.output(0.01 * step)
        for blk, rows in zip(alone, (slice(0, 2), slice(2, 5)), strict=True):
            blk.u["x"] = X[rows]
            blk.output(0.01 * step)
            assert np.allclose(both.y["u"][rows], blk.y["u"], atol=1e-9, rtol=0)
        X = X * 0.9
    last = both.y["u"].copy()
    both.set_state(saved)
    for step in range(3, 6):
        both.u["x"] = xs[step]
        both.output(0.01 * step)
    assert np.array_equal(both.y["u"], last)


def test_a_short_horizon_group_stays_pinned_when_the_long_one_has_stopped():
    """The longer group capped at one iteration, the shorter one iterating on alone in the
    stacked call (small starts: unconstrained steps, the condensed path): its increments
    beyond its own horizon stay pinned, as its own block has them (they were left free
    once only rows of the short horizon were live)."""
    from hycosim.components.quadrotor.nmpc import GaussNewtonMPC, NMPCController

    a = GaussNewtonMPC(P.inertia, 0.01, 20, 6, Q, R, -TAU, TAU, -DU, DU, max_iter=1)
    b = GaussNewtonMPC(P.inertia, 0.01, 12, 3, Q, R, -TAU, TAU, -DU, DU)
    both = NMPCController("both", [a, b], instances=5, period=0.01, groups=[2, 3])
    assert both._stack is not None
    alone = [NMPCController("a", a, instances=2, period=0.01),
             NMPCController("b", b, instances=3, period=0.01)]
    X = _starts(np.random.default_rng(3), 5, False)
    for blk in (both, *alone):
        blk.initialize(0.0)
        blk.u["x"] = X if blk is both else X[:2] if blk is alone[0] else X[2:]
        blk.output(0.0)
    assert np.allclose(both.y["u"][:2], alone[0].y["u"], atol=1e-9, rtol=0)
    assert np.allclose(both.y["u"][2:], alone[1].y["u"], atol=1e-9, rtol=0)


def test_the_block_refuses_what_it_cannot_serve():
    from hycosim.automaton.exceptions import ParameterError
    from hycosim.components.quadrotor.nmpc import GaussNewtonMPC, NMPCController

    gn = GaussNewtonMPC(P.inertia, 0.01, 20, 15, Q, R, -TAU, TAU, -DU, DU)
    other = GaussNewtonMPC(2 * P.inertia, 0.01, 20, 15, Q, R, -TAU, TAU, -DU, DU)
    with pytest.raises(ParameterError, match="must share the inertia"):
        NMPCController("n", [gn, other], instances=2, groups=[1, 1])
    with pytest.raises(ParameterError, match=r"`u0` must lie inside \[u_min, u_max\]"):
        NMPCController("n", gn, instances=2, u0=2 * TAU)
    with pytest.raises(ParameterError, match="`nmpc` must be a GaussNewtonMPC"):
        NMPCController("n", "mpc", instances=2)
    with pytest.raises(ParameterError, match="`period` of block 'n' must be the sample time"):
        NMPCController("n", gn, instances=2, period=0.02)
    with pytest.raises(ParameterError, match="`Nc` must be <= `Np` = 5; got 6"):
        GaussNewtonMPC(P.inertia, 0.01, 5, 6, Q, R, -TAU, TAU, -DU, DU)


def test_groups_of_another_iteration_are_solved_apart():
    """A fixed step beside Armijo cannot share one call: the block solves each group by
    its own design (and stacking them is refused by name)."""
    from hycosim.automaton.exceptions import ParameterError
    from hycosim.components.quadrotor.nmpc import GaussNewtonMPC, NMPCController

    a = GaussNewtonMPC(P.inertia, 0.01, 20, 15, Q, R, -TAU, TAU, -DU, DU)
    b = GaussNewtonMPC(P.inertia, 0.01, 20, 15, Q, R, -TAU, TAU, -DU, DU, alpha=0.2)
    with pytest.raises(ParameterError, match="must share their inertia, Ts, bounds, alpha"):
        GaussNewtonMPC.stacked([a, b], [1, 1])
    both = NMPCController("both", [a, b], instances=2, period=0.01, groups=[1, 1])
    assert both._stack is None
    both.initialize(0.0)
    X = _starts(np.random.default_rng(2), 2, True)
    both.u["x"] = X
    both.output(0.0)
    for i, gn in enumerate((a, b)):
        assert np.allclose(both.y["u"][i], gn.copy().solve(X[i], np.zeros(3)), atol=1e-6)
