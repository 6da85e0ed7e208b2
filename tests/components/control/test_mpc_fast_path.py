"""The MPC's batched QP rows, compiled and numpy active sets, and the single-call fast path."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import Diagram, Master, ParameterError, ShapeError
from hycosim.automaton.native import accelerate
from hycosim.components.control.blocks import MPCController
from hycosim.components.control.mpc import OPTIMAL, LinearMPC
from hycosim.components.quadrotor.attitude import attitude_error_model
from hycosim.components.quadrotor.plant import QuadrotorParams, torque_bounds

P = QuadrotorParams()
A, B = attitude_error_model(P.inertia, 0.01)
TAU = torque_bounds(P)
DU = np.array([0.3, 0.3, 0.03])
Q = np.diag([1000.0] * 3 + [10.0] * 3)


def _paper_mpc(**kw) -> LinearMPC:
    return LinearMPC(A, B, Np=20, Nc=15, Q=Q, R=np.eye(3), u_min=-TAU, u_max=TAU, du_min=-DU,
                     du_max=DU, dt=0.01, **kw)


def test_a_controller_period_other_than_its_design_dt_is_refused():
    mpc = _paper_mpc()
    with pytest.raises(ParameterError, match=r"`period` of block 'm' must be the sample time "
                                             r"its design was made for, dt = 0.01 s; got 0.02"):
        MPCController("m", mpc, period=0.02)
    from hycosim.automaton.blocks import Constant

    d = Diagram()
    d.add(Constant("x", np.zeros(6)))
    d.add(MPCController("m", mpc))
    d.connect("x.out", "m.x")
    with pytest.raises(ParameterError, match=r"block 'm' would run every 0.02 s, but its design "
                                             r"was made for the sample time dt = 0.01 s"):
        Master(d, 0.02)
    Master(d, 0.01)  # the design's own step is fine


@pytest.mark.parametrize("compiled", [False, True])
def test_batched_qp_rows_equal_daqp_and_their_warm_start(compiled):
    lib = accelerate("qp", "auto", None) if compiled else None  # the batched QP's twin
    if compiled and lib is None:
        pytest.skip("no C compiler")
    mpc = _paper_mpc()
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, (40, 6)) * np.array([0.3] * 3 + [1.5] * 3)
    U0 = rng.uniform(-1, 1, (40, 3)) * TAU * 0.9
    Z = mpc.stack(X, U0)
    plans = np.zeros((40, mpc.Nc * 3))
    active = np.zeros((40, 2 * mpc.Nc * 3), np.int8)
    U, status = mpc.solve_rows(Z, plans, active=active, qp=lib)
    assert (status == OPTIMAL).sum() > 30
    for k in np.flatnonzero(status == OPTIMAL):
        lo = np.r_[mpc._du_lo, mpc._u_lo - np.tile(U0[k], mpc.Nc)]
        hi = np.r_[mpc._du_hi, mpc._u_hi - np.tile(U0[k], mpc.Nc)]
        mpc.backend.reset()
        ref, _, _ = mpc.backend.solve(mpc._F @ Z[k], lo, hi)
        np.testing.assert_allclose(plans[k], ref, rtol=0, atol=1e-8)
        v = mpc._S @ ref  # every bound held active is one the solution sits on
        at = np.minimum(np.abs(v - lo), np.abs(v - hi)) < 1e-7
        assert active[k].any() and np.all(at[active[k] != 0])
    # warm-started from those active sets, the same problems give the same plans
    again = np.zeros_like(plans)
    mpc.solve_rows(Z, again, active=active, qp=lib)
    np.testing.assert_allclose(again, plans, rtol=0, atol=1e-12)


def test_compiled_and_numpy_active_sets_agree():
    lib = accelerate("qp", "auto", None)
    if lib is None:
        pytest.skip("no C compiler")
    mpc = _paper_mpc()
    rng = np.random.default_rng(4)
    Z = mpc.stack(rng.uniform(-1, 1, (30, 6)) * np.array([0.3] * 3 + [1.5] * 3),
                  np.zeros((30, 3)))
    du0 = (np.full((30, 3), -0.01), np.full((30, 3), 0.02))
    out = []
    for L in (lib, None):
        plans, act = np.zeros((30, mpc.Nc * 3)), np.zeros((30, 2 * mpc.Nc * 3), np.int8)
        out.append((mpc.solve_rows(Z, plans, du0, active=act, qp=L), plans, act))
    (a, pa, aa), (b, pb, ab) = out
    np.testing.assert_allclose(pa, pb, rtol=0, atol=1e-12)
    assert np.array_equal(a[1], b[1]) and np.array_equal(aa, ab)
    assert np.all(pa[:, :3] >= -0.01 - 1e-9) and np.all(pa[:, :3] <= 0.02 + 1e-9)


def test_solve_fast_path_equals_the_checked_path_and_still_refuses_bad_input():
    mpc, ref = _paper_mpc(), _paper_mpc()
    x, u = np.array([1e-3, -2e-3, 1e-3, 0.0, 1e-2, 0.0]), np.zeros(3)
    for _ in range(5):
        fast = mpc.solve(x, u)
        slow = ref._solve_checked(x, u, None, None, None)
        np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-15)
        np.testing.assert_allclose(mpc.plan, ref.plan, rtol=0, atol=1e-15)
        assert mpc.stats.status == "unconstrained"
        x, u = A @ x + B @ fast, fast
    with pytest.raises(ParameterError, match=r"`u_prev` must lie inside \[u_min, u_max\]"):
        mpc.solve(x, 2 * TAU)
    with pytest.raises(ShapeError):
        mpc.solve(np.zeros(5), u)
    with pytest.raises(ParameterError, match=r"`x`"):
        mpc.solve(np.full(6, np.nan), u)
    big = mpc.solve(np.array([0.5, 0, 0, 0, 0, 0]), np.zeros(3))  # the QP path
    assert mpc.stats.status == "optimal" and np.all(np.abs(big) <= TAU + 1e-12)
