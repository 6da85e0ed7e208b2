"""The quadrotor plant: parameters, hover, free fall, yaw, RK4 order, validation, non-finite
states, and a fleet equal to single plants."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import (
    Constant,
    Diagram,
    ParameterError,
    ShapeError,
    SimulationError,
    simulate,
)
from hycosim.automaton.integrate import rk4
from hycosim.components.quadrotor.mixer import RotorFault
from hycosim.components.quadrotor.plant import (
    QuadrotorFleet,
    QuadrotorParams,
    QuadrotorPlant,
    dynamics,
    fleet_dynamics,
)

P = QuadrotorParams()


def _open_loop(f_t, torque, x0, t_stop, h=0.01, substeps=1):
    plant = QuadrotorPlant("p", P, x0, substeps=substeps, disturbance_inputs=False)
    d = Diagram([Constant("f", [f_t]), Constant("tau", torque), plant])
    d.connect("f.out", "p.f_t")
    d.connect("tau.out", "p.torque")
    return simulate(d, h, t_stop)


def test_params_defaults_are_the_px4_x500():
    assert (P.m, P.Ixx, P.Iyy, P.Izz, P.l, P.C, P.t_max, P.g) == \
        (2.0, 0.021667, 0.021667, 0.040, 0.246, 0.016, 8.55, 9.81)


def test_hover_stays_at_rest_for_10_s():
    x0 = np.zeros(12)
    x0[:3] = [1.0, -2.0, 5.0]
    tr = _open_loop(P.m * P.g, [0, 0, 0], x0, 10.0)
    assert np.max(np.abs(tr["p.state"] - x0)) < 1e-12


def test_free_fall_matches_exact_parabola():
    x0 = np.zeros(12)
    x0[2] = 100.0
    tr = _open_loop(0.0, [0, 0, 0], x0, 3.0)
    assert np.max(np.abs(tr["p.state"][:, 2] - (100.0 - 0.5 * P.g * tr.t ** 2))) < 1e-9
    assert np.max(np.abs(tr["p.state"][:, 5] + P.g * tr.t)) < 1e-9


def test_pure_yaw_torque_turns_only_psi():
    tau3 = 0.01
    tr = _open_loop(P.m * P.g, [0, 0, tau3], np.zeros(12), 2.0)
    x = tr["p.state"]
    assert np.allclose(x[:, 8], 0.5 * tau3 / P.Izz * tr.t ** 2, atol=1e-12)
    others = np.delete(x, [8, 11], axis=1)
    assert np.max(np.abs(others)) < 1e-12


def test_rk4_order_is_four():
    rng = np.random.default_rng(1)
    x0 = np.concatenate([np.zeros(6), rng.uniform(-0.3, 0.3, 3), rng.uniform(-1, 1, 3)])
    tau = np.array([0.05, -0.03, 0.01])
    f = lambda t, x: fleet_dynamics(x, 1.1 * P.m * P.g, tau, P)  # noqa: E731
    ref = rk4(f, 0.0, x0, 1.0, 4096)
    steps = np.array([8, 16, 32, 64])
    errs = np.array([np.max(np.abs(rk4(f, 0.0, x0, 1.0, int(n)) - ref)) for n in steps])
    slope = np.polyfit(np.log(1.0 / steps), np.log(errs), 1)[0]  # log error vs log step
    assert 3.8 < slope < 4.2, slope


def test_dynamics_validates_shapes():
    with pytest.raises(ShapeError, match=r"`state` must have shape \(12,\); got shape \(11,\)"):
        dynamics(np.zeros(11), 0.0, np.zeros(3), P)
    with pytest.raises(ShapeError, match=r"`torque` must have shape \(3,\); got shape \(2,\)"):
        dynamics(np.zeros(12), 0.0, np.zeros(2), P)


def test_params_validation():
    with pytest.raises(ParameterError, match=r"`m` must be a positive number; got -1.0"):
        QuadrotorParams(m=-1.0)
    with pytest.raises(ParameterError, match=r"`Izz` must be a positive number; got 0"):
        QuadrotorParams(Izz=0)
    with pytest.raises(ParameterError, match=r"`t_max` must exceed m\*g/4 = 4.905 N"):
        QuadrotorParams(t_max=4.9)
    with pytest.raises(ParameterError, match=r"`eta` must be in \[0.0, 1.0\]; got 1.2"):
        RotorFault(0, 1.2)
    with pytest.raises(ParameterError, match=r"`rotor` must be 0, 1, 2 or 3; got 4"):
        RotorFault(4, 0.5)
    with pytest.raises(ShapeError, match=r"`x0` must have shape \(12,\); got shape \(3,\)"):
        QuadrotorPlant("p", P, np.zeros(3))
    with pytest.raises(ParameterError, match=r"unknown keyword `mass`; allowed: C, Ixx"):
        P.replace(mass=3.0)


def test_non_finite_state_stops_the_run_and_names_the_agent():
    fleet = QuadrotorFleet("fleet", 3, P)
    d = Diagram([fleet])
    for i in range(3):
        d.set_input(f"fleet.f_t{i}", [P.m * P.g])
        d.set_input(f"fleet.torque{i}", [0, 0, 0])
        d.set_input(f"fleet.noise{i}", [0, 0, np.inf] if i == 1 else [0, 0, 0])
        d.set_input(f"fleet.disturbance{i}", [0, 0, 0])
    with np.errstate(invalid="ignore"), \
            pytest.raises(SimulationError, match=r"fleet 'fleet': the state of agent\(s\) \[1\] "
                                              r"became non-finite in the step from t = 0 s") as e:
        simulate(d, 0.01, 1.0)
    assert e.value.block == "fleet" and e.value.t == 0.0


def test_fleet_agrees_with_single_plants():
    rng = np.random.default_rng(3)
    n = 5
    x0 = np.zeros((n, 12))
    x0[:, 6:12] = rng.uniform(-0.2, 0.2, (n, 6))
    fleet = QuadrotorFleet("fleet", n, P, x0, substeps=2)
    singles = [QuadrotorPlant(f"p{i}", P, x0[i], substeps=2) for i in range(n)]
    d = Diagram([fleet, *singles])
    for i in range(n):
        tau = rng.uniform(-0.05, 0.05, 3)
        noise, dist = rng.uniform(-1, 1, 3), rng.uniform(-0.5, 0.5, 3)
        for tgt, port in ((f"fleet.f_t{i}", f"p{i}.f_t"), (f"fleet.torque{i}", f"p{i}.torque"),
                          (f"fleet.noise{i}", f"p{i}.noise"),
                          (f"fleet.disturbance{i}", f"p{i}.disturbance")):
            val = {"f_t": [P.m * P.g * 1.05], "torque": tau, "noise": noise,
                   "disturbance": dist}[port.split(".")[1]]
            d.set_input(tgt, val)
            d.set_input(port, val)
    tr = simulate(d, 0.01, 2.0)
    for i in range(n):
        assert np.max(np.abs(tr[f"fleet.state{i}"] - tr[f"p{i}.state"])) < 1e-12
