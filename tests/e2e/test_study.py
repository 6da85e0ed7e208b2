"""The paper study's system: switching behaviour, hard bounds in every built-in
scenario, and the recorded states against the plant equations."""

from __future__ import annotations

from dataclasses import replace
from itertools import pairwise

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.components.quadrotor.plant import QuadrotorParams, fleet_dynamics
from hycosim.studies.scenario import load_scenario
from hycosim.studies.simulation import simulate_scenario


@pytest.fixture(scope="module")
def noise_runs():
    sc = load_scenario("paper-noise", {"duration": 12.0})
    return sc, simulate_scenario(sc, "hybrid")[1], simulate_scenario(sc, "mpc")[1]


def test_nominal_hybrid_never_switches():
    s = simulate_scenario(load_scenario("paper-nominal", {"duration": 12.0}), "hybrid")[1]
    assert s["switches"] == [] and s["time_in_tube_s"] == [0.0] * 4


def test_noise_switches_to_tube_after_the_noise_and_lowers_the_error(noise_runs):
    sc, hyb, mpc = noise_runs
    to_tube = [x["t"] for x in hyb["switches"] if x["to"] == "TUBE"]
    assert to_tube and min(to_tube) >= sc.disturbance.noise_start
    assert np.mean(hyb["metrics"]["rms_attitude_error_rad"]) < \
        np.mean(mpc["metrics"]["rms_attitude_error_rad"])


@pytest.mark.parametrize("scenario", ["paper-nominal", "paper-noise", "paper-fault",
                                      "paper-maneuver"])
@pytest.mark.parametrize("controller", ["hybrid", "mpc", "tube"])
def test_hard_bounds_hold_in_every_builtin_scenario(scenario, controller):
    s = simulate_scenario(load_scenario(scenario, {"duration": 12.0}), controller)[1]
    assert s["metrics"]["constraint_violations"] == 0
    if scenario not in ("paper-fault", "paper-maneuver"):
        # The rotor fault and the maneuver's gust are disturbances outside the tube's W: the
        # deviation can leave Z, the tightened first step can be empty and the fallback
        # (counted) takes over.
        assert s["solver"]["fallbacks"] == 0
    tb = np.array(s["bounds"]["torque_Nm"])
    assert np.all(np.array(s["metrics"]["max_abs_torque_Nm"]) <= tb + 1e-9)


def test_recorded_states_obey_the_plant_equations():
    """Each recorded step x_k -> x_{k+1} (every 10th), re-integrated from x_k with the
    recorded held inputs by an independent solver (scipy DOP853, rtol 1e-11), agrees
    with the trace: the RK4 local error is O(h^5)."""
    from scipy.integrate import solve_ivp

    sc = load_scenario("paper-fault", {"duration": 12.0})
    tr = simulate_scenario(sc, "hybrid")[0]
    P, h = QuadrotorParams(), sc.dt
    worst = 0.0
    for i in range(4):
        x = tr[f"agent{i}.state"]
        f_t, tau = tr[f"agent{i}.f_t"][:, 0], tr[f"agent{i}.torque"]
        for k in range(0, len(x) - 1, 10):
            def rhs(t, y, f=f_t[k], u=tau[k]):
                return fleet_dynamics(y, f, u, P)

            sol = solve_ivp(rhs, (0.0, h), x[k],
                            method="DOP853", rtol=1e-11, atol=1e-12)
            worst = max(worst, float(np.max(np.abs(sol.y[:, -1] - x[k + 1]))))
    assert worst < 1e-8, worst


def test_sensing_range_and_sinusoid_from_the_scenario(tmp_path):
    """A sensing range shorter than some slot distances drops those edges: the summary lists
    the topologies the run went through; a sinusoid adds to the attitude noise."""
    sc = load_scenario("paper-nominal", {"duration": 2.0, "formation.sensing_range": 1.9,
                                         "disturbance.sine_amplitude": [0.5, 0.0, 0.0],
                                         "disturbance.sine_frequency": [20.0, 0.0, 0.0]})
    tr, s, info = simulate_scenario(sc, "hybrid")
    edges = [sorted(map(tuple, t["edges"])) for t in s["topologies"]]
    # Slots 0-(-1,1) and 1-(-2,0)... are 1.41 m apart; agents 1 and 3 are 2 m apart (no edge).
    assert len(edges) == 1 and (1, 3) not in edges[0] and (0, 1) in edges[0]
    assert s["metrics"]["constraint_violations"] == 0
    calm = simulate_scenario(load_scenario("paper-nominal", {"duration": 2.0}), "hybrid")[0]
    roll, roll0 = tr["agent0.state"][:, 6], calm["agent0.state"][:, 6]
    assert np.max(np.abs(roll - roll0)) > 1e-5  # the 20 Hz roll disturbance shows up
    assert np.allclose(tr["agent0.state"][:, 7], calm["agent0.state"][:, 7], atol=1e-3)


@pytest.mark.parametrize("controller", ["hybrid", "mpc", "tube"])
def test_attitude_controllers_and_agent_blocks_roll_back_bit_identically(controller):
    """Save every block of the formation mid-run, run on, restore, run again: same numbers."""
    from hycosim.automaton import Master
    from hycosim.studies.builder import build

    sc = load_scenario("paper-noise", {"duration": 7.0, "controller.kind": controller})
    d, _ = build(sc)
    stateful = [b for b in d.blocks.values() if not b.stateless]
    assert all(b.supports_rollback for b in stateful)
    Master(d, sc.dt, record=[]).run(6.0)  # brings every block to t = 6 s (noise is on)
    snap = [(b, b.get_state()) for b in stateful]

    order = [d.blocks[n] for n in d.build()]

    def bind(b):
        for c in d.connections:
            if c.dst == b.name:
                b.u[c.dst_port] = d.blocks[c.src].y[c.src_port]

    def advance():  # the master's Gauss-Seidel step, by hand, from t = 6 s
        for k in range(50):
            t = 6.0 + k * 0.01
            for b in order:
                bind(b)
                b.output(t)
            for b in order:
                bind(b)
                b.do_step(t, 0.01)
        return np.concatenate([d.blocks["plant"].x.ravel()])

    first = advance()
    for b, s in snap:
        b.set_state(s)
    assert np.array_equal(advance(), first)


def test_the_maneuver_scenario_exercises_the_qp_within_the_bounds():
    """paper-maneuver (built in) is where the bounds bind: >= 10 % of the hybrid's
    agent-steps solve a constrained QP, a real share of the commands sit on a bound, the
    commanded torque and its rate never leave the bounds, and the fallbacks are counted."""
    s = simulate_scenario(load_scenario("paper-maneuver"), "hybrid")[1]
    sv, m = s["solver"], s["metrics"]
    assert sv["qp"] / sv["solves"] >= 0.10, sv
    assert m["active_bound_steps"] >= 0.05 * s["steps"] * s["agents"]
    assert m["constraint_violations"] == 0 and isinstance(sv["fallbacks"], int)
    assert s["status"] == "ok"


def test_effort_and_after_onset_metrics():
    """RMS torque and torque rate recomputed from the trace by hand; the after-onset
    errors use the samples from the first disturbance on (5 s in paper-noise; a run
    without disturbance has its onset at 0, so both RMS agree)."""
    from hycosim.studies.metrics import disturbance_onset

    sc = load_scenario("paper-noise", {"duration": 7.0})
    tr, s, _ = simulate_scenario(sc, "hybrid")
    m = s["metrics"]
    tau = tr["agent2.torque_cmd"]
    assert np.isclose(m["rms_torque_Nm"][2], np.sqrt(np.mean(np.sum(tau ** 2, axis=1))))
    rate = np.diff(tau, axis=0) / sc.dt
    assert np.isclose(m["rms_torque_rate_Nm_per_s"][2], np.sqrt(np.mean(np.sum(rate ** 2, 1))))
    k = tr.t >= 5.0 - 1e-9
    e = tr["agent2.state"][k, 6:9] - tr["agent2.attitude_ref"][k]
    assert m["disturbance_onset_s"] == 5.0
    assert np.isclose(m["rms_attitude_error_after_onset_rad"][2],
                      np.sqrt(np.mean(np.sum(e ** 2, axis=1))))
    assert disturbance_onset(load_scenario("paper-fault")) == 10.0
    nom = simulate_scenario(load_scenario("paper-nominal", {"duration": 1.0}), "mpc")[1]
    assert nom["metrics"]["disturbance_onset_s"] == 0.0
    assert nom["metrics"]["rms_position_error_after_onset_m"] == \
        nom["metrics"]["rms_position_error_m"]


def test_matched_pid_has_the_tubes_feedback_gains_and_bandwidth():
    """pid_tuning = 'tube': the PID's kp and kd per axis are the tube's -K diagonal, and
    the dominant pole of I s^2 + kd s + kp (continuous) is the dominant eigenvalue of the
    discrete A + B K taken to continuous time, ln(z) / dt, to 2 %."""
    from hycosim.components.quadrotor.attitude import attitude_error_model
    from hycosim.studies.builder import build, controllers

    sc = load_scenario("paper-noise", {"controller.pid-attitude.tuning": "tube"})
    P = QuadrotorParams()
    K = controllers(sc, P)[1].K
    d, _ = build(replace(sc, controller=replace(sc.controller, kind="pid-attitude")))
    pid = d.blocks["ctrl"].pid
    assert np.allclose(pid.kp, -np.diag(K[:, :3])) and np.allclose(pid.kd, -np.diag(K[:, 3:]))
    A, B = attitude_error_model(P.inertia, sc.dt)
    z = np.linalg.eigvals(A + B @ K)
    slow_discrete = np.max(np.log(np.abs(z)) / sc.dt)
    I = np.array(P.inertia)
    slow_pid = max(np.max(np.roots([I[a], pid.kd[a], pid.kp[a]]).real) for a in range(3))
    assert abs(slow_pid / slow_discrete - 1) < 0.02, (slow_pid, slow_discrete)
    default = build(load_scenario("paper-noise", {"controller.kind": "pid-attitude"}))[0]
    assert np.allclose(default.blocks["ctrl"].pid.kp, I * 15.0 ** 2)
    with pytest.raises(ParameterError, match=r"`controller.pid-attitude.tuning` must be one of"):
        load_scenario("paper-noise", {"controller.pid-attitude.tuning": "fast"})


def test_dwell_on_the_tube_to_mpc_edge_only():
    """controller.hybrid.dwell_edges = 'to-mpc': the MPC -> TUBE edge has no dwell, TUBE -> MPC
    keeps it, and in closed loop every TUBE episode lasts at least the dwell."""
    from hycosim.studies.builder import build

    sc = load_scenario("paper-noise", {"duration": 12.0, "controller.hybrid.dwell_edges": "to-mpc"})
    dwell = sc.controller.hybrid.dwell
    edges = {(e.source, e.target): e.dwell for e in build(sc)[0].blocks["ctrl"]._edges}
    assert edges == {("MPC", "TUBE"): 0.0, ("TUBE", "MPC"): dwell}
    both = build(load_scenario("paper-noise"))[0].blocks["ctrl"]._edges
    assert [e.dwell for e in both] == [dwell, dwell]
    sw = [x for x in simulate_scenario(sc, "hybrid")[1]["switches"] if x["agent"] == 0]
    tube = [b["t"] - a["t"] for a, b in pairwise(sw) if a["to"] == "TUBE"]
    assert tube and min(tube) >= dwell - 1e-9
    with pytest.raises(ParameterError, match=r"`controller.hybrid.dwell_edges` must be one of"):
        load_scenario("paper-noise", {"controller.hybrid.dwell_edges": "exit"})
