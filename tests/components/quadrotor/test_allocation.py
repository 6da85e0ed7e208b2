"""Control allocation: the physical limit against an independent LP, exact allocation inside
the rotor limits, the allocator's fault checks, and a fleet equal to its agents."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.components.quadrotor.allocation import ControlAllocator, allocate
from hycosim.components.quadrotor.mixer import RotorFault
from hycosim.components.quadrotor.plant import QuadrotorParams, mixer_matrix, torque_bounds
from hycosim.components.quadrotor.trim import fault_limits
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
