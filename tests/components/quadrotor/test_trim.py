"""The fault trim limit against an independent feasibility LP."""

import numpy as np
import pytest
from hycosim.automaton import ParameterError
from hycosim.components.quadrotor.plant import QuadrotorParams, mixer_matrix, torque_bounds
from hycosim.components.quadrotor.trim import fault_trim_limit, trim_commands
from scipy.optimize import linprog

P = QuadrotorParams()
TB = torque_bounds(P)


def feasible(rotor, eta, thrust_range=(0.5, 1.2)):
    """Is there a command T (4) with delivered wrench [m g, 0, 0, 0], the commanded
    torques inside the bounds, the total in range and every rotor in [0, t_max]?"""
    M = mixer_matrix(P)
    E = np.ones(4)
    E[rotor] = eta
    mg = P.m * P.g
    A_ub = np.vstack([M[1:], -M[1:], M[:1], -M[:1]])
    b_ub = np.concatenate([TB, TB, [thrust_range[1] * mg], [-thrust_range[0] * mg]])
    res = linprog(np.zeros(4), A_ub=A_ub, b_ub=b_ub, A_eq=M * E, b_eq=[mg, 0, 0, 0],
                  bounds=[(0, P.t_max)] * 4, method="highs")
    return res.status == 0


def test_limit_matches_the_lp_and_the_x500_numbers():
    lim = fault_trim_limit(P, TB)
    for r in lim:
        # x500: the yaw bound 0.031392 N m sets eta >= 1 / 1.4 (about 0.714) for every rotor
        assert r["binding"] == "tau3" and r["eta_min"] == pytest.approx(1 / 1.4, rel=1e-9)
        assert feasible(r["rotor"], r["eta_min"] + 1e-6)
        assert not feasible(r["rotor"], r["eta_min"] - 1e-6)
    assert TB[2] == pytest.approx(0.031392)


def test_limit_follows_other_bounds():
    tb = np.array([0.3, 0.3, 1.0])  # roll/pitch bound tighter, yaw generous
    for r in fault_trim_limit(P, tb, (0.5, 1.5)):
        assert r["binding"] in ("tau1", "tau2", "t_max")
        lo = r["eta_min"]
        M = mixer_matrix(P)
        E = np.ones(4)
        E[r["rotor"]] = lo + 1e-6
        assert abs(np.linalg.solve(M * E, [P.m * P.g, 0, 0, 0])[r["rotor"]]) <= P.t_max


def test_trim_commands_hover_with_the_fault():
    f, tau, T = trim_commands(P, 0, 0.8)
    delivered = mixer_matrix(P) @ (T * np.array([0.8, 1, 1, 1]))
    assert np.allclose(delivered, [P.m * P.g, 0, 0, 0], atol=1e-12)
    assert f == pytest.approx(P.m * P.g / 4 * (3 + 1 / 0.8))
    with pytest.raises(ParameterError, match=r"`eta` must be in \(0, 1\]; got 0"):
        trim_commands(P, 0, 0)
    with pytest.raises(ParameterError, match=r"`rotor` must be 0, 1, 2 or 3; got 4"):
        trim_commands(P, 4, 0.5)
    with pytest.raises(ParameterError, match=r"`torque_bounds` must be > 0"):
        fault_trim_limit(P, [0.1, 0.0, 0.1])
