"""``controller.kind = "nmpc"``: its design is the settings' GaussNewtonMPC, its runs of
tuning groups are its own runs, and it refuses what it cannot serve."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.components.quadrotor.nmpc import GaussNewtonMPC, NMPCController
from hycosim.components.quadrotor.plant import QuadrotorParams, torque_bounds
from hycosim.studies import controllers as C
from hycosim.studies.builder import build
from hycosim.studies.controllers.nmpc import nmpc_design
from hycosim.studies.scenario import load_scenario
from hycosim.studies.simulation import simulate_seeds, simulate_tunings

TUNED = {"controller.nmpc.Np": 12, "controller.nmpc.Nc": 3, "controller.nmpc.q_angle": 400.0,
         "controller.nmpc.q_rate": 0.3, "controller.nmpc.max_iter": 3}


def test_the_design_is_the_settings_problem():
    sc = load_scenario("paper-noise", TUNED)
    p = QuadrotorParams()
    gn = nmpc_design(sc.controller.nmpc, C.Model.of(sc, p))
    tau = torque_bounds(p)
    assert isinstance(gn, GaussNewtonMPC) and (gn.Np, gn.Nc, gn.max_iter) == (12, 3, 3)
    assert gn.alpha is None  # Armijo
    Q = np.diag([400.0] * 3 + [0.3] * 3)
    assert np.allclose(gn.Qh.T @ gn.Qh, Q, rtol=1e-12, atol=1e-12)
    assert np.allclose(gn.Rh.T @ gn.Rh, np.eye(3)) and np.array_equal(gn.u_max, tau)
    assert np.array_equal(gn.du_max, np.array(sc.controller.du_max))
    _, info = build(load_scenario("paper-noise", {"controller.kind": "nmpc"}))
    assert isinstance(info.controllers[0], NMPCController)


def test_tuning_groups_run_as_their_own_runs():
    """Two tunings in one fleet (one block, a group each) give each run's own summary."""
    scs = [load_scenario("paper-bounds", {"duration": 0.3, "controller.kind": "nmpc", **o})
           for o in ({}, TUNED)]
    got, info = simulate_tunings(scs, [1, 2], traces=False)
    assert len(info.controllers) == 1
    want = [s for sc in scs for _, s in simulate_seeds(sc, [1, 2])[0]]
    for (_, s1), s0 in zip(got, want, strict=True):
        assert s1["status"] == s0["status"] == "ok"
        for k in ("rms_attitude_error_rad", "rms_torque_rate_Nm_per_s"):
            assert np.allclose(s1["metrics"][k], s0["metrics"][k], rtol=1e-9, atol=1e-15)
        assert s1["solver"] == s0["solver"]


@pytest.mark.parametrize("over, match", [
    ({"controller.offset_free": True}, r"needs `controller.offset_free` = false; got true"),
    ({"controller.angle_bound": [0.01, 0.01, 0.0]},
     r"needs `controller.angle_bound` and `rate_bound` all 0; got \[0.01, 0.01, 0.0"),
])
def test_it_refuses_a_disturbance_input_and_state_bounds(over, match):
    sc = load_scenario("paper-noise", {"controller.kind": "nmpc", **over})
    with pytest.raises(ParameterError, match=match):
        build(sc)


def test_its_control_horizon_is_checked():
    with pytest.raises(ParameterError, match=r"`controller.nmpc.Nc` must be <= "
                                             r"`controller.nmpc.Np` = 5; got 6"):
        load_scenario("paper-noise", {"controller.nmpc.Np": 5, "controller.nmpc.Nc": 6})
