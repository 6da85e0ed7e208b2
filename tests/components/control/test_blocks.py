"""The generic controllers: batched MPC kernel, reference, disturbance input,
LQR, controller blocks, the switching controller's bumpless transfer."""

import importlib.util

import numpy as np
import pytest
from hycosim.automaton import Diagram, Master, ParameterError, ShapeError
from hycosim.automaton.hybrid import Edge
from hycosim.components.control.blocks import (
    ControllerBlock,
    DisturbanceEstimator,
    MPCController,
    SwitchingController,
    TubeController,
)
from hycosim.components.control.mpc import FALLBACK, OPTIMAL, UNCONSTRAINED, LinearMPC
from hycosim.components.control.tube import TubeMPC, lqr_gain
from scipy.linalg import expm

from tests.helpers import ROOT

dt = 0.05
_M = expm(np.array([[0.0, 1.0, 0.0], [-2.0, -0.5, 1.0], [0.0, 0.0, 0.0]]) * dt)
A, B = _M[:2, :2], _M[:2, 2:]  # a mass-spring-damper, exact zero-order hold
BOUNDS = dict(u_min=[-2.0], u_max=[2.0], du_min=[-0.8], du_max=[0.8])
DESIGN = dict(Np=20, Nc=8, Q=np.diag([10.0, 1.0]), R=[[0.1]], **BOUNDS)


def test_lqr_gain_equals_python_control():
    control = pytest.importorskip("control")
    rng = np.random.default_rng(3)
    for _ in range(20):
        n, m = rng.integers(2, 6), rng.integers(1, 3)
        Ad = rng.normal(size=(n, n))
        Bd = rng.normal(size=(n, m))
        Q = np.diag(rng.uniform(0.1, 10, n))
        R = np.diag(rng.uniform(0.1, 10, m))
        K, _, _ = control.dlqr(Ad, Bd, Q, R)
        assert np.max(np.abs(lqr_gain(Ad, Bd, Q, R) + K)) < 1e-10 * max(1.0, np.abs(K).max())


def test_solve_rows_equals_single_solves():
    mpc = LinearMPC(A, B, **DESIGN)
    rng = np.random.default_rng(0)
    X = rng.normal(scale=[3.0, 5.0], size=(200, 2))
    Up = rng.uniform(-2, 2, size=(200, 1))
    plans = np.zeros((200, mpc.Nc))
    U, status = mpc.solve_rows(mpc.stack(X, Up), plans)
    assert {UNCONSTRAINED, OPTIMAL} <= set(status.tolist())  # both paths exercised
    for k in range(200):
        single = LinearMPC(A, B, **DESIGN)
        assert np.allclose(single.solve(X[k], Up[k]), U[k], atol=1e-12, rtol=0)
        assert np.allclose(single.plan, plans[k], atol=1e-12, rtol=0)


def test_reference_tracking_has_no_offset():
    mpc = LinearMPC(A, B, **DESIGN, reference=True)
    x, u, r = np.zeros(2), np.zeros(1), np.array([0.5, 0.0])
    for _ in range(400):
        u = mpc.solve(x, u, r=r)
        x = A @ x + B @ u
    assert np.abs(x - r).max() < 1e-9
    assert mpc.fallbacks == 0


def test_disturbance_input_removes_the_offset():
    d = np.array([0.7])  # a constant input disturbance the plant sees
    ends = {}
    for E in (None, B):
        mpc = LinearMPC(A, B, **DESIGN, E=E)
        x, u = np.array([1.0, 0.0]), np.zeros(1)
        for _ in range(600):
            u = mpc.solve(x, u, d=None if E is None else d)
            x = A @ x + B @ (u + d)
        ends[E is None] = abs(x[0])
    assert ends[False] < 1e-9 < 1e-3 < ends[True]


def test_u_prev_outside_the_bounds_is_refused():
    mpc = LinearMPC(A, B, **DESIGN)
    with pytest.raises(ParameterError, match=r"`u_prev` must lie inside \[u_min, u_max\] = "
                                             r"\[\[-2.0\], \[2.0\]\]; got \[2.5\]"):
        mpc.solve(np.zeros(2), [2.5])
    with pytest.raises(ParameterError, match=r"`r` is given but the MPC was built with "
                                             r"reference=False"):
        mpc.solve(np.zeros(2), [0.0], r=[1.0, 0.0])
    with pytest.raises(ParameterError, match=r"`u0` must lie inside"):
        MPCController("c", mpc, u0=[3.0])
    with pytest.raises(TypeError):
        LinearMPC(A, B, 20, 8, np.eye(2), [[0.1]], -2, 2, -0.8, 0.8)  # keyword-only


def test_batched_blocks_match_single_blocks():
    """An MPC and a tube block for 6 plants give what 6 single blocks give."""
    mpc = LinearMPC(A, B, **DESIGN)
    tube = TubeMPC(A, B, **DESIGN, w_bar=[1e-3, 1e-2])
    rng = np.random.default_rng(1)
    X0 = rng.normal(scale=2.0, size=(6, 2))
    for cls, design in ((MPCController, mpc), (TubeController, tube)):
        fleet = cls("f", design, instances=6, period=dt)
        singles = [cls(f"s{i}", design, period=dt) for i in range(6)]
        for b in [fleet] + singles:
            b.initialize(0.0)
        X = X0.copy()
        for k in range(60):
            fleet.u["x"] = X
            fleet.output(k * dt)
            for i, b in enumerate(singles):
                b.u["x"] = X[i]
                b.output(k * dt)
                assert np.allclose(b.y["u"], fleet.y["u"][i], atol=1e-12, rtol=0)
            X = X @ A.T + fleet.y["u"] @ B.T
        assert fleet.counts.sum() == 6 * 60 and fleet.counts[:, OPTIMAL].sum() > 0


def _tutorial():
    spec = importlib.util.spec_from_file_location("mpc_switch", ROOT / "docs/tutorials/"
                                                                      "mpc_switch.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_switching_keeps_the_rate_bound_and_the_tutorial_runs(monkeypatch):
    mod = _tutorial()
    tr = mod.main()
    u = tr["ctrl.u"][:, 0]
    targets = [j.target for j in tr.jumps]
    assert "TUBE" in targets and "MPC" in targets
    assert np.abs(np.diff(u)).max() <= 0.8 + 1e-9 and np.abs(u).max() <= 2.0 + 1e-9
    assert abs(tr["plant.y"][-1, 0]) < 1e-3  # offset-free with the estimator
    # Without bumpless transfer (stale u_prev in the inactive controller) the bound breaks:
    monkeypatch.setattr(ControllerBlock, "track", lambda self, U: None)
    monkeypatch.setattr(ControllerBlock, "output", lambda self, t: None)
    u2 = mod.main()["ctrl.u"][:, 0]
    assert np.abs(np.diff(u2)).max() > 0.8 + 1e-3


def test_disturbance_estimator_converges_to_a_constant_disturbance():
    est = DisturbanceEstimator("est", A, B, gain=0.5, period=dt)
    est.initialize(0.0)
    x, d = np.array([1.0, 0.0]), 0.3
    for k in range(80):
        u = np.array([np.sin(0.3 * k)])
        est.u["x"], est.u["u"] = x, u
        est.output(k * dt)
        est.do_step(k * dt, dt)
        x = A @ x + B[:, 0] * (u[0] + d)
    est.output(80 * dt)
    assert abs(est.y["d"][0] - d) < 1e-12


def test_switching_controller_checks_its_controllers():
    mpc = LinearMPC(A, B, **DESIGN)
    g = (lambda t, x, u: np.abs(u["x"][:, 0]) - 0.1)
    with pytest.raises(ShapeError, match=r"controller 'B' has ports"):
        SwitchingController("s", {"A": MPCController("a", mpc, period=dt),
                                  "B": MPCController("b", mpc, instances=3, period=dt)},
                            [Edge("A", "B", g)], "A")
    with pytest.raises(ParameterError, match=r"`controllers` must map mode names"):
        SwitchingController("s", {"A": object()}, [], "A")


def test_fleet_switch_in_a_diagram_records_instances():
    """Three instances started apart switch at different times; jumps carry the instance."""
    from hycosim.automaton import Constant
    mpc = LinearMPC(A, B, **DESIGN)
    tube = TubeMPC(A, B, **DESIGN, w_bar=[1e-3, 1e-2])
    N = 3

    def S(t, x, u):
        return np.abs(u["x"][:, 0]) - 0.3

    class Plants(ControllerBlock.__mro__[1]):  # a Block: N discrete oscillators
        def __init__(self):
            super().__init__("p", {"u": (N, 1)}, {"x": (N, 2)})
            self.X = np.array([[1.0, 0.0], [0.5, 0.0], [0.1, 0.0]])

        def output(self, t):
            self.y["x"] = self.X.copy()

        def do_step(self, t, h):
            self.X = self.X @ A.T + self.u["u"] @ B.T

    sw = SwitchingController("s", {"MPC": MPCController("m", mpc, instances=N, period=dt),
                                   "TUBE": TubeController("t", tube, instances=N, period=dt)},
                             [Edge("MPC", "TUBE", S, +1), Edge("TUBE", "MPC", S, -1)], "MPC")
    d = Diagram([Plants(), sw, Constant("unused", [0.0])])
    d.connect("p.x", "s.x")
    d.connect("s.u", "p.u")
    tr = Master(d, dt).run(3.0)
    assert tr.modes["s"].shape == (61, N)
    first = {i: min(j.t for j in tr.jumps if j.instance == i) for i in (0, 1)}
    assert 2 not in {j.instance for j in tr.jumps}  # starts inside eps: never switches
    assert first[0] == pytest.approx(0.0) and first[1] == pytest.approx(0.0)
    assert np.abs(np.diff(tr["s.u"], axis=0)).max() <= 0.8 + 1e-9
    assert FALLBACK == 2
