"""A controller's fallback is logged by its cause: a tube whose tightened problem has no
plan that keeps its state bounds is an "infeasible tightened problem", not a "solver
failure" (the first move's box alone said nothing about the state bounds). The cause is
the QP solver's own finding (DAQP's exit flag, quadprog's inconsistent constraints),
checked here against a linear program on the bounds (LinearMPC.has_solution), which is
checked against cvxpy."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.components.control.blocks import TubeController
from hycosim.components.control.mpc import LinearMPC
from hycosim.components.control.tube import TubeMPC

cp = pytest.importorskip("cvxpy")


def _random(seed: int):
    rng = np.random.default_rng(seed)
    A = np.eye(3) + 0.1 * rng.standard_normal((3, 3))
    B = 0.2 * rng.standard_normal((3, 1))
    xmax = rng.uniform(0.3, 1.0, 3)
    mpc = LinearMPC(A, B, Np=5, Nc=3, Q=np.eye(3), R=np.eye(1), u_min=-1, u_max=1,
                    du_min=-0.4, du_max=0.4, x_min=-xmax, x_max=xmax)
    x = rng.uniform(-1.4, 1.4, 3) * xmax
    u_prev = rng.uniform(-0.5, 0.5, 1)
    return mpc, A, B, xmax, x, u_prev


def _cvx_feasible(A, B, xmax, x, u_prev, du0=None) -> bool:
    dU = cp.Variable((3, 1))
    cons, u = [cp.abs(dU) <= 0.4], u_prev
    if du0 is not None:
        cons += [dU[0] >= du0[0], dU[0] <= du0[1]]
    for k in range(5):
        u = u + dU[k] if k < 3 else u
        cons.append(cp.abs(u) <= 1)
        x = A @ x + B @ u
        cons.append(cp.abs(x) <= xmax)
    prob = cp.Problem(cp.Minimize(0), cons)
    prob.solve(solver=cp.CLARABEL)
    return prob.status == "optimal"


def test_has_solution_agrees_with_cvxpy():
    both = set()
    for seed in range(40):
        mpc, A, B, xmax, x, u_prev = _random(seed)
        z = mpc.stack(x, u_prev)
        got = mpc.has_solution(z)
        assert got == _cvx_feasible(A, B, xmax, x, u_prev), seed
        both.add(got)
        # a first-increment box that excludes every plan's first move
        du0 = (np.array([0.1]), np.array([0.2]))
        assert mpc.has_solution(z, du0) == _cvx_feasible(A, B, xmax, x, u_prev, du0)
    assert both == {True, False}
    assert not mpc.has_solution(z, (np.array([0.3]), np.array([0.2])))  # an empty box


@pytest.mark.parametrize("solver", ["daqp", "quadprog"])
def test_the_qp_solvers_verdict_of_infeasibility_is_the_linear_programs(solver):
    seen = set()
    for seed in range(40):
        mpc, A, B, xmax, x, u_prev = _random(seed)
        mpc = LinearMPC(A, B, Np=5, Nc=3, Q=np.eye(3), R=np.eye(1), u_min=-1, u_max=1,
                        du_min=-0.4, du_max=0.4, x_min=-xmax, x_max=xmax, solver=solver)
        feasible = mpc.has_solution(mpc.stack(x, u_prev))
        mpc.solve(x, u_prev)
        assert (list(mpc.infeasible) == [0]) == (not feasible), seed
        assert (mpc.stats.status == "fallback") == (not feasible), seed
        seen.add(feasible)
    assert seen == {True, False}


def test_a_tube_that_cannot_keep_its_state_bounds_logs_an_infeasible_problem():
    dt = 0.1
    A = np.array([[1, dt], [0, 1]])
    B = np.array([[0.5 * dt ** 2], [dt]])
    tube = TubeMPC(A, B, Np=15, Nc=10, Q=np.diag([10.0, 1.0]), R=0.1 * np.eye(1),
                   u_min=[-1.0], u_max=[1.0], du_min=[-1.0], du_max=[1.0],
                   w_bar=0.3 * np.array([0.5 * dt ** 2, dt]), x_min=[-0.5, -0.6],
                   x_max=[0.5, 0.6])
    block = TubeController("t", tube, instances=3, kernel="numpy")
    block.initialize(0.0)
    # inside the bounds; beyond the position bound; at the bound moving out fast
    block.u["x"] = np.array([[0.1, 0.0], [0.9, 0.0], [0.45, 0.6]])
    block.output(0.0)
    causes = {i: c for _, i, c in block.events if c != "projection"}
    assert 0 not in causes
    assert causes[1] == "infeasible tightened problem"
    assert not tube.nominal.has_solution(np.concatenate([block.u["x"][1], [0.0]]))
    z = np.concatenate([block.u["x"][2], [0.0]])
    if 2 in causes:  # a fallback there is the problem's, never the solver's
        assert causes[2] == "infeasible tightened problem"
        assert not tube.nominal.has_solution(z)
    assert "solver failure" not in causes.values()
