"""Fault tolerance (issue 24): the offset-free tube through a steady-state target, the
fault-aware allocation, the rotor-efficiency estimate and the three limits."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.components.control.tube import TubeMPC
from hycosim.components.quadrotor.allocation import ControlAllocator, allocate
from hycosim.components.quadrotor.attitude import attitude_error_model
from hycosim.components.quadrotor.mixer import RotorFault
from hycosim.components.quadrotor.plant import QuadrotorParams, mixer_matrix, torque_bounds
from hycosim.components.quadrotor.trim import fault_limits
from hycosim.studies.builder import controllers
from hycosim.studies.paper.fault import fault_scenario, survival
from hycosim.studies.scenario import load_scenario
from hycosim.studies.simulation import simulate_scenario
from scipy.optimize import linprog

P = QuadrotorParams()


def _lp_feasible(eta_k: float, rotor: int) -> bool:
    """An independent feasibility LP: rotor commands T in [0, t_max] whose delivered wrench
    M diag(eta) T is hover, [m g, 0, 0, 0]."""
    eta = np.ones(4)
    eta[rotor] = eta_k
    A = mixer_matrix(P) * eta
    res = linprog(np.zeros(4), A_eq=A, b_eq=[P.m * P.g, 0, 0, 0], bounds=[(0, P.t_max)] * 4,
                  method="highs")
    return res.status == 0


@pytest.mark.parametrize("rotor", [0, 1, 2, 3])
def test_the_physical_limit_is_where_an_independent_lp_stops_finding_a_hover(rotor):
    lim = fault_limits(P, torque_bounds(P))[rotor]["physical"]
    lo, hi = 0.3, 1.0  # bisection on the LP's feasibility, to 1e-8
    assert _lp_feasible(hi, rotor) and not _lp_feasible(lo, rotor)
    while hi - lo > 1e-8:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _lp_feasible(mid, rotor) else (mid, hi)
    # HiGHS accepts equality residuals up to its feasibility tolerance (1e-7), which moves
    # the boundary it finds by ~1e-8 in eta
    assert lim == pytest.approx(hi, abs=1e-7)
    assert lim == pytest.approx(P.m * P.g / (4 * P.t_max), rel=1e-12)  # 0.5737


def test_the_three_limits_of_paper_fault_in_closed_form():
    """Box (D16): C q (1/eta - 1) = tau3 -> 0.7143; tightened: the same inside the tube's
    nominal yaw bound tau3 - h_KZ (0.0172 N m) -> 0.8204, the old offset-free tube's loss."""
    sc = load_scenario("paper-fault", {"controller.offset_free": True})
    _, tube, tau, _ = controllers(sc, P)
    q = P.m * P.g / 4
    (lim, *_) = fault_limits(P, tau, tube.kz)
    assert lim["box"] == pytest.approx(1 / (1 + tau[2] / (P.C * q)), rel=1e-12)
    assert lim["tightened"] == pytest.approx(1 / (1 + (tau[2] - tube.kz[2]) / (P.C * q)),
                                             rel=1e-12)
    assert (lim["physical"], lim["box"], lim["tightened"]) == pytest.approx(
        (0.5737, 0.7143, 0.8204), abs=1e-4)


def test_allocation_is_exact_inside_the_rotor_limits_and_gives_up_yaw_first():
    eta = np.array([0.6, 1.0, 1.0, 1.0])
    M = mixer_matrix(P)
    w = np.array([[P.m * P.g, 0.01, -0.02, 0.005],      # exact
                  [P.m * P.g, 0.0, 0.3, -0.03],         # rotor 0 saturates: less yaw
                  [5 * P.t_max, 0.0, 0.0, 0.0]])        # infeasible thrust: clipped
    T, how = allocate(w, eta, P)
    assert how.tolist() == [0, 1, 2]
    assert np.all((T >= 0) & (T <= P.t_max))
    delivered = (T * eta) @ M.T
    np.testing.assert_allclose(delivered[0], w[0], atol=1e-12)
    np.testing.assert_allclose(delivered[1, :3], w[1, :3], atol=1e-12)  # thrust, roll, pitch
    # the yaw is the realisable one nearest to the request: here the smallest, by an LP
    Md = M * eta
    lp = linprog(Md[3], A_eq=Md[:3], b_eq=w[1, :3], bounds=[(0, P.t_max)] * 4, method="highs")
    assert w[1, 3] < delivered[1, 3] == pytest.approx(lp.fun, abs=1e-7)
    assert np.isclose(T[1], P.t_max).any()  # a rotor on its limit


def test_the_allocator_checks_its_faults():
    with pytest.raises(ParameterError, match="`faults` must map agents 0..1"):
        ControlAllocator("a", P, {5: [RotorFault(0, 0.5)]}, instances=2)
    with pytest.raises(ParameterError, match="allocation"):
        load_scenario("paper-fault", {"controller.allocation": "maybe"})


N_BAR = np.array([3.0, 3.0, 0.3])  # paper-fault's tube_noise_bound (rad/s^2)
W_BAR = np.concatenate([0.5 * 0.01 ** 2 * N_BAR, 0.01 * N_BAR])
DU = np.array([0.3, 0.3, 0.03])  # paper-fault's du_max


def _tube(**kw):
    A, B = attitude_error_model(P.inertia, 0.01)
    tau = torque_bounds(P)
    return A, B, TubeMPC(A, B, Np=20, Nc=15, Q=np.diag([1000.0] * 3 + [10.0] * 3),
                         R=np.eye(3), u_min=-tau, u_max=tau, du_min=-DU,
                         du_max=DU, w_bar=W_BAR,
                         Qk=np.diag([2000.0] * 3 + [20.0] * 3), Rk=0.05 * np.eye(3), **kw)


def test_the_offset_free_tube_cancels_a_disturbance_beyond_its_tightened_bounds():
    """x+ = A x + B (u + d) with a yaw torque disturbance larger than the nominal bound
    u_max - h_KZ but inside u_max: the target u_s = -d (full box) holds x at 0 and the
    applied input never leaves the bounds (the old design could not reach -d)."""
    A, B = attitude_error_model(P.inertia, 0.01)
    A, B, tube = _tube(E=B)
    d = np.array([0.0, 0.0, -0.9 * tube.u_max[2]])
    assert -d[2] > tube.nominal.u_max[2]  # beyond the tightened bound
    x, u = np.zeros(6), np.zeros(3)
    tube.start(x, u, d=d)
    us = []
    for _ in range(1500):
        u = tube.solve(x, u, d=d)  # the estimate is exact here
        us.append(u)
        x = A @ x + B @ (u + d)
    us = np.array(us)
    assert np.all(np.abs(us) <= tube.u_max + 1e-12)
    np.testing.assert_allclose(us[-1], -d, atol=1e-9)
    np.testing.assert_allclose(x, 0.0, atol=1e-9)
    assert tube.clipped == 0


def test_the_tube_tracks_a_reference_and_checks_its_inputs():
    A, B, tube = _tube(reference=True)
    r = np.array([0.02, -0.01, 0.05, 0, 0, 0])
    x, u = np.zeros(6), np.zeros(3)
    tube.start(x, u, r=r)
    for _ in range(1500):
        u = tube.solve(x, u, r=r)
        x = A @ x + B @ u
    np.testing.assert_allclose(x, r, atol=1e-9)
    with pytest.raises(ParameterError, match="`r` required"):
        tube.solve(x, u)


@pytest.mark.parametrize("controller", ["tube", "hybrid"])
def test_offset_free_tube_and_hybrid_keep_control_past_the_old_0_82_limit_under_noise(
        controller):
    """eta = 0.80 < 0.8204 (the closed-form loss of the old design) under the paper's noise,
    20 seeds, 10 s after the fault: every seed keeps control, as offset-free MPC does (the
    envelope experiment, studies/paper/fault.py, bisects the limit with 60 s)."""
    sc = fault_scenario(0.80, 0, {"controller.offset_free": True}, after=10.0)
    res = survival(sc, controller, range(1, 21))
    assert res["p_survive"] == 1.0, res["losses"][:3]


def test_the_estimated_efficiency_converges_and_lets_the_hybrid_fly_at_0_6():
    sc = load_scenario("paper-fault", {"controller.allocation": "estimated", "duration": 15.0})
    sc = replace(sc, fault=(replace(sc.fault[0], eta=0.6),))
    tr, s, _ = simulate_scenario(sc, "hybrid")
    assert s["status"] == "ok"
    eta = tr["agent1.eta_hat"]
    far = np.abs(eta[:, 0] - 0.6) >= 0.02
    settled = tr.t[np.flatnonzero(far)[-1] + 1] - 10.0  # from then on within 0.02
    assert 0.0 < settled < 3.0
    np.testing.assert_array_equal(eta[:, 1:], 1.0)  # the healthy rotors are left alone
    np.testing.assert_array_equal(tr["agent0.eta_hat"], 1.0)  # and the healthy agents


def test_the_tube_block_with_a_reference_and_an_estimate_equals_the_single_design():
    """TubeController(instances=3) with inputs r and d (numpy path: the kernel has no target)
    gives, row by row, what TubeMPC.solve gives for each instance alone."""
    from hycosim.components.control.blocks import TubeController

    A, B = attitude_error_model(P.inertia, 0.01)
    _, _, tube = _tube(E=B, reference=True)
    blk = TubeController("t", tube, instances=3, period=0.01)
    assert blk._lib is None and set(blk.inputs) == {"x", "r", "d"}
    rng = np.random.default_rng(3)
    R, D = rng.normal(0, 0.01, (3, 6)), rng.normal(0, 0.005, (3, 3))
    X, U = rng.normal(0, 0.01, (3, 6)), np.zeros((3, 3))
    singles = [_tube(E=B, reference=True)[2] for _ in range(3)]
    for s, x, u, r, d in zip(singles, X, U, R, D, strict=True):
        s.start(x, u, d=d, r=r)
    blk.initialize(0.0)
    Xs = X.copy()
    for _ in range(50):
        blk.u.update(x=Xs, r=R, d=D)
        blk.output(0.0)
        Ub = blk.y["u"].copy()
        for i, s in enumerate(singles):
            np.testing.assert_allclose(Ub[i], s.solve(Xs[i], U[i], d=D[i], r=R[i]),
                                       atol=1e-12)
        U = Ub
        Xs = Xs @ A.T + (U + D) @ B.T


@pytest.mark.parametrize("allocation", ["known", "estimated"])
def test_allocation_fleet_equals_agents(allocation):
    """One wiring for both layouts: the allocator and the estimator per agent give the
    fleet's trace (to 1e-9), also for the estimate."""
    sc = load_scenario("paper-fault", {"duration": 10.5, "controller.allocation": allocation})
    sc = replace(sc, fault=(replace(sc.fault[0], eta=0.6),))
    fl, _, _ = simulate_scenario(sc, "mpc", layout="fleet")
    ag, _, _ = simulate_scenario(sc, "mpc", layout="agents")
    for i in range(4):
        for sig in ("state", "thrusts") + (("eta_hat",) if allocation == "estimated" else ()):
            assert np.abs(fl[f"agent{i}.{sig}"] - ag[f"agent{i}.{sig}"]).max() < 1e-9
    if allocation == "estimated":  # detected and adapting within 0.5 s of the fault
        assert fl["agent1.eta_hat"][-1, 0] < 0.9
