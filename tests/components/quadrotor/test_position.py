"""The position layer: attitude inversion and the tilt limit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hycosim.components.quadrotor.plant import (
    QuadrotorParams,
    dynamics,
)
from hycosim.components.quadrotor.position import PositionLayer, attitude_from_acceleration
from hypothesis import given, settings
from hypothesis import strategies as st

P = QuadrotorParams()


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
