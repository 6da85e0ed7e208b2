"""Switched attitude matrices and dwell times (components/control/switching_stability.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.components.control.switching_stability import (
    analyze_switching,
    certificate_check,
    dwell_time_lmi,
    dwell_time_lyapunov,
    switched_mpc_tube,
)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt
    plt.close("all")


def test_switched_matrices_are_the_controllers_laws():
    """One step of each mode from an unconstrained state equals the real controllers."""
    from hycosim.components.quadrotor.plant import QuadrotorParams
    from hycosim.studies.builder import controllers
    from hycosim.studies.scenario import load_scenario

    sc = load_scenario("paper-noise")
    p = sc.plant
    params = QuadrotorParams(**{k: getattr(p, k) for k in ("m", "Ixx", "Iyy", "Izz", "l", "C",
                                                  "t_max", "g")})
    mpc, tube, _, _ = controllers(sc, params)
    modes = switched_mpc_tube(mpc, tube)
    b = modes.blocks
    rng = np.random.default_rng(3)
    x, u_prev = 1e-5 * rng.normal(size=6), 1e-5 * rng.normal(size=3)
    s = np.zeros(18)
    s[b["x"]], s[b["u_prev"]], s[b["z"]], s[b["v_prev"]] = x, u_prev, x, u_prev
    u = mpc.solve(x, u_prev)
    assert mpc.stats.status == "unconstrained"
    s1 = modes.M["MPC"] @ s
    assert np.allclose(s1[b["u_prev"]], u, atol=1e-14)
    assert np.allclose(s1[b["x"]], mpc.A @ x + mpc.B @ u, atol=1e-14)
    # Tube after its reset (z := x, v := u_prev), then with a deviation e = x - z.
    tube.start(x, u_prev)
    z, v = tube.z.copy(), tube.v_prev.copy()
    x2 = x + 1e-6 * rng.normal(size=6)
    u2 = tube.solve(x2, u_prev)
    s[b["x"]], s[b["z"]], s[b["v_prev"]] = x2, z, v
    s2 = modes.M["TUBE"] @ s
    assert np.allclose(s2[b["u_prev"]], u2, atol=1e-14)
    assert np.allclose(s2[b["z"]], tube.z, atol=1e-14)
    assert np.allclose(s2[b["v_prev"]], tube.v_prev, atol=1e-14)


def test_dwell_time_where_no_common_function_exists():
    # Both Schur (eigenvalues 0.5), but A2 A1 has spectral radius > 1: no common function.
    A1 = np.array([[0.5, 2.0], [0.0, 0.5]])
    A2 = A1.T.copy()
    assert max(abs(np.linalg.eigvals(A2 @ A1))) > 1
    res = analyze_switching({"a": A1, "b": A2}, dwell_steps=10)
    assert res["common"]["found"] is False and res["covered"]
    D = res["dwell_lmi"]["steps"]
    # Independent checks: periodic switching with dwell D is stable, with D - 1 it is not
    # (so the Geromel-Colaneri bound is tight here), and the LMI certificate holds.
    rho = lambda d: max(abs(np.linalg.eigvals(np.linalg.matrix_power(A2, d)
                                              @ np.linalg.matrix_power(A1, d))))
    assert rho(D) < 1 < rho(D - 1)
    P1, P2 = res["dwell_lmi"]["P"]
    for Ai, Pi, Pj in ((A1, P1, P2), (A2, P2, P1)):
        AD = np.linalg.matrix_power(Ai, D)
        assert np.linalg.eigvalsh(Ai.T @ Pi @ Ai - Pi)[-1] < 0
        assert np.linalg.eigvalsh(AD.T @ Pj @ AD - Pi)[-1] < 0
    lyap = dwell_time_lyapunov([A1, A2])
    assert lyap["steps"] >= D and rho(lyap["steps"]) < 1
    assert lyap["mu"] * lyap["lambda"] ** lyap["steps"] < 1
    assert "NOT covered" in analyze_switching({"a": A1, "b": A2}, dwell_steps=D - 1)[
        "statement"]
    assert dwell_time_lmi([A1, A2], max_steps=2)["steps"] is None
    unstable = analyze_switching({"a": 1.1 * np.eye(2), "b": A1})
    assert unstable["covered"] is False and "not Schur stable" in unstable["statement"]
    assert certificate_check([A1], -np.eye(2))["valid"] is False  # P not positive definite
    # V = s's is no certificate for A1 (||A1|| > 1) but is one for 0.5 I.
    assert certificate_check([A1], np.eye(2))["valid"] is False
    assert certificate_check([0.5 * np.eye(2)], np.eye(2))["contraction_per_step"] == \
        pytest.approx([0.25])
