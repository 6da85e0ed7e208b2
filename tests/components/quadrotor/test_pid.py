"""The cascaded quadrotor PID: hover and a 1 m step."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import (
    Constant,
    Diagram,
    simulate,
)
from hycosim.components.control.pid import step_response_metrics
from hycosim.components.quadrotor.mixer import Mixer
from hycosim.components.quadrotor.pid import AttitudePID, PositionPID
from hycosim.components.quadrotor.plant import (
    QuadrotorParams,
    QuadrotorPlant,
    torque_bounds,
)
from hycosim.components.quadrotor.position import PositionLayer

P = QuadrotorParams()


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
