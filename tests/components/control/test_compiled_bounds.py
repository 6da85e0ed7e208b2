"""The compiled MPC kernels on designs with state and output bounds (hard and soft): the
batched dual active set (``k_mpc_qp``) against its numpy reference
(``LinearMPC._active_set``) row for row, the soft design's penalty test from the kernel's
multipliers, the fleet block compiled against numpy step for step, and the compiled
block's plans against cvxpy's solution of the same problem."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton.native import agree
from hycosim.components.control.blocks import MPCController
from hycosim.components.control.compiled import fits
from hycosim.components.control.mpc import OPTIMAL, LinearMPC

N_, M_, NP, NC = 4, 2, 6, 4


def _design(seed: int, **kw) -> tuple[LinearMPC, np.ndarray]:
    """A random (A, B) with state bounds and an output bound (the layout of
    tests/test_constraints.py), and the bounds' half widths."""
    rng = np.random.default_rng(seed)
    A = np.eye(N_) + 0.1 * rng.standard_normal((N_, N_))
    B = 0.2 * rng.standard_normal((N_, M_))
    xmax = rng.uniform(0.3, 1.0, N_)
    C, D = rng.standard_normal((1, N_)), rng.standard_normal((1, M_))
    mpc = LinearMPC(A, B, Np=NP, Nc=NC, Q=np.diag(rng.uniform(0.5, 2, N_)),
                    R=np.diag(rng.uniform(0.1, 1, M_)), u_min=-1, u_max=1, du_min=-0.5,
                    du_max=0.5, x_min=-xmax, x_max=xmax, C=C, D=D, y_min=[-0.8], y_max=[0.8],
                    **kw)
    return mpc, xmax


def _rows(mpc: LinearMPC, xmax: np.ndarray, k: int, seed: int) -> np.ndarray:
    """``k`` stacked z = [x, u_prev]: states from well inside to beyond the bounds."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.3, 1.3, (k, N_)) * xmax
    U = rng.uniform(-0.5, 0.5, (k, M_))
    return np.ascontiguousarray(np.hstack([X, U]))


def _qp():
    from hycosim.components.control.blocks import MPCController as _M  # registers "qp"

    mpc, _ = _design(0)
    qp = _M("probe", mpc, instances=1)._qp
    if qp is None:
        pytest.skip("the compiled kernels are not available (no C compiler)")
    return qp


@pytest.mark.parametrize("soft", [False, True])
def test_the_batched_qp_equals_its_numpy_reference_row_for_row(soft):
    qp = _qp()
    checked = optimal = state_active = 0
    for seed in range(12):
        mpc, xmax = _design(seed, **({"soft": True, "penalty": 5.0} if soft else {}))
        assert fits(mpc, outputs=True) and mpc.kernel_arrays.nv == mpc.n_bounds > 2 * NC * M_
        Z = _rows(mpc, xmax, 16, seed)
        rows = np.arange(len(Z), dtype=np.int64)
        plans_c, plans_n = np.zeros((16, NC * M_)), np.zeros((16, NC * M_))
        act_c = np.zeros((16, mpc.n_bounds), np.int8)
        act_n = act_c.copy()
        st_c, info_c = np.full(16, 2, np.int8), np.zeros((16, 2), np.int64)
        lamy = np.zeros(16)
        qp.solve(mpc, Z, rows, None, act_c, plans_c, st_c, info_c, lamy)
        for i in range(16):
            res = mpc._active_set(Z[i], None, act_n[i])
            if res is None:
                assert st_c[i] != OPTIMAL
                continue
            checked += 1
            assert st_c[i] == OPTIMAL
            optimal += 1
            plans_n[i], (it, active) = res
            # operation for operation: equal to rounding
            np.testing.assert_allclose(plans_c[i], plans_n[i], rtol=0, atol=1e-12)
            assert tuple(info_c[i]) == (it, active)
            np.testing.assert_array_equal(act_c[i], act_n[i])
            assert lamy[i] == pytest.approx(mpc._lam_y, rel=1e-10, abs=1e-14)
            state_active += bool(np.any(act_c[i, 2 * NC * M_:]))
    assert checked >= 60 and optimal >= 60
    # rows with a state or output bound active (the kernel's new part) were among them
    assert state_active >= 10


@pytest.mark.parametrize("soft", [False, True])
def test_the_fleet_block_compiled_equals_numpy_with_state_bounds(soft):
    _qp()
    mpc, xmax = _design(3, **({"soft": True, "penalty": 2.0} if soft else {}))
    rng = np.random.default_rng(5)
    n = 6
    agree(lambda k: MPCController("m", mpc, instances=n, kernel=k),
          lambda k: {"x": rng.uniform(-1.4, 1.4, (n, N_)) * xmax}, 25,
          after=lambda b: np.hstack([b.plans, b.active]), tol=1e-12)
    # and the softened rows are the same ones, logged at the same steps
    blocks = {}
    for k in ("c", "numpy"):
        rng = np.random.default_rng(5)
        b = MPCController("m", mpc, instances=n, kernel=k)
        b.initialize(0.0)
        for step in range(25):
            b.u["x"] = rng.uniform(-1.4, 1.4, (n, N_)) * xmax
            b.output(0.01 * step)
        blocks[k] = b
    assert blocks["c"].events == blocks["numpy"].events
    assert blocks["c"]._counts.tolist() == blocks["numpy"]._counts.tolist()
    if soft:
        assert any(cause == "softened" for _, _, cause in blocks["c"].events)


def test_the_compiled_block_plans_are_cvxpys():
    """A hard design's fleet block on the compiled path: every row whose hard problem is
    feasible gets cvxpy/Clarabel's solution of the same problem (written from the
    dynamics), to 2e-5."""
    cp = pytest.importorskip("cvxpy")
    _qp()
    mpc, xmax = _design(7)
    Z = _rows(mpc, xmax, 10, 11)
    b = MPCController("m", mpc, instances=len(Z), kernel="c")
    b.initialize(0.0)
    b.u["x"] = Z[:, :N_]
    b.u_prev[:] = Z[:, N_:]
    b.output(0.0)
    checked = 0
    for i, z in enumerate(Z):
        x0, u_prev = z[:N_], z[N_:]
        dU = cp.Variable((NC, M_))
        cons, u, x, cost, U = [], u_prev, x0, 0, []
        for k in range(NP):
            u = u + dU[k] if k < NC else u
            U.append(u)
        # the output bound from the first move on (C x_k + D u_k), then at every step
        cons.append(cp.abs(mpc.Cy[-1] @ x0 + mpc.Dy[-1] @ U[0]) <= 0.8)
        for k in range(NP):
            x = mpc.A @ x + mpc.B @ U[k]
            cost += cp.quad_form(x, mpc.Q)
            cons += [cp.abs(x) <= xmax,
                     cp.abs(mpc.Cy[-1] @ x + mpc.Dy[-1] @ U[min(k + 1, NC - 1)]) <= 0.8]
        cost += sum(cp.quad_form(dU[k], mpc.R) for k in range(NC))
        cons += [cp.abs(U[k]) <= 1 for k in range(NC)] + [cp.abs(dU) <= 0.5]
        prob = cp.Problem(cp.Minimize(cost), cons)
        prob.solve(solver=cp.CLARABEL)
        if prob.status != "optimal":
            continue
        checked += 1
        np.testing.assert_allclose(b.plans[i], dU.value.ravel(), atol=2e-5)
    assert checked >= 4
