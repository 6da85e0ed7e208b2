"""The mixer: mix and unmix, fault torques, saturation and lag, fault schedules."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hycosim.components.quadrotor.mixer import Mixer, RotorFault, efficiency
from hycosim.components.quadrotor.plant import (
    QuadrotorParams,
    mix,
    unmix,
)

P = QuadrotorParams()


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
