"""The quadrotor agent: plant, mixer, position layer, disturbances, PID."""

from __future__ import annotations

import math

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
from hycosim.components.control.pid import step_response_metrics
from hycosim.components.quadrotor.disturbances import ConstantDisturbance, Sinusoid, WhiteNoise
from hycosim.components.quadrotor.mixer import Mixer, RotorFault, efficiency
from hycosim.components.quadrotor.pid import AttitudePID, PositionPID
from hycosim.components.quadrotor.plant import (
    QuadrotorFleet,
    QuadrotorParams,
    QuadrotorPlant,
    dynamics,
    fleet_dynamics,
    mix,
    torque_bounds,
    unmix,
)
from hycosim.components.quadrotor.position import PositionLayer, attitude_from_acceleration
from hypothesis import given, settings
from hypothesis import strategies as st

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


def test_mix_unmix_round_trip_and_fault_torque():
    rng = np.random.default_rng(0)
    for _ in range(100):
        T = rng.uniform(0, P.t_max, 4)
        f, tau = mix(T, P)
        assert np.allclose(unmix(f, tau, P), T, rtol=0, atol=1e-13)
    # Hover thrust on all rotors, rotor 0 (T1) at eta = 0.5: by (7)-(9)
    # tau1 = 0, tau2 = l*(0.5 T - T) = -l T/2, tau3 = -C*(0.5 T) + C T - C T + C T = C T/2.
    Th = P.m * P.g / 4
    mixer = Mixer("m", P, faults=[RotorFault(0, 0.5, t_start=0.0)])
    mixer.u["f_t"], mixer.u["torque"] = np.array([P.m * P.g]), np.zeros(3)
    mixer.output(0.0)
    assert np.allclose(mixer.y["thrusts"], [0.5 * Th, Th, Th, Th], atol=1e-14)
    assert np.allclose(mixer.y["torque"], [0.0, -P.l * Th / 2, P.C * Th / 2], atol=1e-14)
    assert mixer.y["f_t"][0] == pytest.approx(3.5 * Th)


def test_mixer_saturates_and_lags():
    mixer = Mixer("m", P)
    mixer.u["f_t"], mixer.u["torque"] = np.array([4 * P.t_max]), np.array([5.0, 0.0, 0.0])
    mixer.output(0.0)
    assert np.all(mixer.y["thrusts"] <= P.t_max) and np.all(mixer.y["thrusts"] >= 0)
    assert mixer.y["saturated"][0] == 2
    lag = Mixer("lag", P, motor_tau=0.05)
    lag.initialize(0.0)
    lag.u["f_t"], lag.u["torque"] = np.array([P.m * P.g * 1.2]), np.zeros(3)
    for k in range(10):
        lag.do_step(k * 0.01, 0.01)
    Th = P.m * P.g / 4
    assert np.allclose(lag.thrust, 1.2 * Th - 0.2 * Th * math.exp(-0.1 / 0.05))


def test_fault_schedule():
    faults = [RotorFault(2, 0.7, 1.0), RotorFault(2, 0.4, 3.0)]
    assert np.array_equal(efficiency(faults, 0.5), [1, 1, 1, 1])
    assert np.array_equal(efficiency(faults, 2.0), [1, 1, 0.7, 1])
    assert np.array_equal(efficiency(faults, 3.0), [1, 1, 0.4, 1])


@settings(max_examples=200, deadline=None)
@given(st.floats(0, math.radians(29.9)), st.floats(-math.pi, math.pi), st.floats(-5, 5),
       st.floats(-math.pi, math.pi))
def test_attitude_inversion_reproduces_the_acceleration(tilt, direction, az, psi):
    a3 = az + P.g
    horiz = a3 * math.tan(tilt)
    accel = np.array([horiz * math.cos(direction), horiz * math.sin(direction), az])
    f_t, phi, theta = attitude_from_acceleration(accel, psi, P)
    x = np.zeros(12)
    x[6:9] = [phi, theta, psi]
    got = dynamics(x, f_t, np.zeros(3), P)[3:6]
    assert np.max(np.abs(got - accel)) < 1e-12


def test_position_layer_limits_tilt_to_30_deg():
    layer = PositionLayer("pl", P)
    layer.u["state"], layer.u["psi_ref"] = np.zeros(12), np.zeros(1)
    layer.u["accel"] = np.array([50.0, 0.0, 0.0])
    layer.output(0.0)
    phi, theta, _ = layer.y["attitude_ref"]
    assert math.degrees(math.acos(math.cos(phi) * math.cos(theta))) == pytest.approx(30.0)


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


def test_batched_white_noise_gives_each_agent_its_own_seeds_stream_whatever_n():
    """Agent i's samples are default_rng(seed_i).standard_normal, clipped, times sigma (what
    a single-agent source with that seed gives), in a fleet of any size; a second
    initialize rewinds every stream, and get_state / set_state resume one."""
    sigma, clip = np.array([1.0, 0.5, 0.1]), 3.0
    ref = np.clip(np.random.default_rng(42).standard_normal((40, 3)), -clip, clip) * sigma
    for n, seeds in ((1, [42]), (3, [5, 42, 6]), (7, [1, 2, 3, 4, 5, 6, 42])):
        wn = WhiteNoise("n", sigma, instances=n, seeds=seeds, chunk=16)
        k = seeds.index(42)
        for _ in range(2):  # the second pass after initialize: the same numbers
            wn.initialize(0.0)
            got = []
            for step in range(40):
                wn.output(step * 0.01)
                got.append(wn.y["out"][k].copy())
                if step == 20:
                    state = wn.get_state()
            assert np.array_equal(np.array(got), ref), n
        wn.set_state(state)
        wn.output(0.21)
        assert np.array_equal(wn.y["out"][k], ref[21])


def test_disturbance_sources_start_time_seed_and_bound():
    wn = WhiteNoise("n", [0.1, 0.2, 0.0], t_start=0.5, seed=7)
    a = simulate(Diagram([wn]), 0.01, 2.0)["n.out"]
    b = simulate(Diagram([WhiteNoise("n", [0.1, 0.2, 0.0], t_start=0.5, seed=7)]), 0.01,
                 2.0)["n.out"]
    c = simulate(Diagram([WhiteNoise("n", [0.1, 0.2, 0.0], t_start=0.5, seed=8)]), 0.01,
                 2.0)["n.out"]
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.all(a[:50] == 0) and np.all(np.abs(a) <= wn.bound())
    assert np.std(a[50:, 1]) == pytest.approx(0.2, rel=0.15)
    s = Sinusoid("s", [1, 0, 0], [5, 0, 0], t_start=1.0)
    out = simulate(Diagram([s]), 0.01, 2.0)["s.out"][:, 0]
    t = np.arange(201) * 0.01
    assert np.allclose(out, np.where(t >= 1.0, np.sin(2 * np.pi * 5 * (t - 1.0)), 0.0))
    cd = ConstantDisturbance("c", [0.5, -0.2, 0.0], t_start=0.3)
    assert np.array_equal(cd.bound(), [0.5, 0.2, 0.0])


def _pid_loop(ref_pos, x0=None, t_stop=10.0, dt=0.01):
    tmax = torque_bounds(P)
    ref = np.zeros(9)
    ref[:3] = ref_pos
    d = Diagram([Constant("ref", ref), PositionPID("pos", dt), PositionLayer("layer", P),
                 Constant("psi", [0.0]), AttitudePID("att", P.inertia, dt, torque_max=tmax),
                 Mixer("mixer", P), QuadrotorPlant("plant", P, x0, disturbance_inputs=False)])
    for src, dst in [("ref.out", "pos.reference"), ("plant.state", "pos.state"),
                     ("pos.accel", "layer.accel"), ("plant.state", "layer.state"),
                     ("psi.out", "layer.psi_ref"), ("layer.attitude_ref", "att.attitude_ref"),
                     ("plant.state", "att.state"), ("layer.f_t", "mixer.f_t"),
                     ("att.torque", "mixer.torque"), ("mixer.f_t", "plant.f_t"),
                     ("mixer.torque", "plant.torque")]:
        d.connect(src, dst)
    return simulate(d, dt, t_stop)


def test_pid_holds_hover():
    x0 = np.zeros(12)
    x0[2] = 1.0
    tr = _pid_loop([0.0, 0.0, 1.0], x0, 5.0)
    assert np.max(np.abs(tr["plant.state"][:, :3] - [0, 0, 1])) < 1e-9


def test_pid_tracks_a_1m_step_with_reported_overshoot_and_settling():
    tr = _pid_loop([1.0, 0.0, 0.0], None, 15.0)
    m = step_response_metrics(tr.t, tr["plant.state"][:, 0], 1.0)
    # Measured: overshoot 23.6 %, settling (2 %) 6.87 s (triple pole at -1.2 rad/s).
    assert 15.0 < m["overshoot_pct"] < 30.0
    assert 4.0 < m["settling_time_s"] < 9.0
    assert m["final_value"] == pytest.approx(1.0, abs=0.01)
    assert np.max(np.abs(tr["mixer.saturated"])) == 0
