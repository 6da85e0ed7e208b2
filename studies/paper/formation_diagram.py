"""The paper's formation as a block diagram, built block by block.

reference -> consensus law (neighbours through the graph) -> per agent:
position layer (thrust, desired attitude) -> attitude controller (hybrid
MPC/tube-MPC, MPC, tube or PID) -> mixer (rotor limits, faults) -> plant
(one vectorised fleet of N quadrotors) -> back to the law and controllers.
Disturbances enter the plant: white noise on the attitude accelerations and
a constant translational acceleration.

This is how a user writes their own study: each block is created and wired
explicitly. ``python studies/paper/formation_diagram.py`` builds the default
scenario, runs 5 s and prints the wiring and the final positions.
"""

from __future__ import annotations

import numpy as np

from automaton import Constant, Diagram, Sum
from components.quadrotor.disturbances import ConstantDisturbance, Sinusoid, WhiteNoise
from components.formation.consensus import ConsensusLaw
from components.formation.graph import build_topology
from components.quadrotor.attitude import HybridAttitude, MPCAttitude, TubeAttitude
from components.quadrotor.mixer import Mixer, RotorFault
from components.control.mpc import LinearMPC
from components.quadrotor.attitude import attitude_error_model
from components.quadrotor.pid import AttitudePID, PositionPID
from components.quadrotor.position import PositionLayer
from components.quadrotor.plant import QuadrotorFleet, QuadrotorParams, torque_bounds
from components.formation.reference import CircleReference
from components.control.tube import TubeMPC

__all__ = ["build", "controllers"]


def controllers(sc: dict, params: QuadrotorParams):
    """The attitude MPC and tube-MPC of one agent from the scenario's numbers."""
    c, dist, dt = sc["controller"], sc["disturbance"], sc["dt"]
    A, B = attitude_error_model(params.inertia, dt)
    Q = np.diag([c["q_angle"]] * 3 + [c["q_rate"]] * 3)
    R = c["r_rate"] * np.eye(3)
    tau = torque_bounds(params)
    du = np.array(c["du_max"], dtype=float)
    mpc = LinearMPC(A, B, c["Np"], c["Nc"], Q, R, -tau, tau, -du, du, solver=c["solver"])
    n_bar = np.array(dist["tube_noise_bound"], dtype=float)
    w_bar = np.concatenate([0.5 * dt ** 2 * n_bar, dt * n_bar])
    Qk = np.diag([c["lqr_q_angle"]] * 3 + [c["lqr_q_rate"]] * 3)
    tube = TubeMPC(A, B, c["Np"], c["Nc"], Q, R, -tau, tau, -du, du, w_bar=w_bar, Qk=Qk,
                   Rk=c["lqr_r"] * np.eye(3), solver=c["solver"])
    return mpc, tube, tau, du


def build(sc: dict, *, controller: str | None = None, plant_blocks=None) -> tuple[Diagram, dict]:
    """Assemble the formation diagram of scenario ``sc``.

    Parameters
    ----------
    controller : {'hybrid', 'mpc', 'tube', 'pid', 'pid-attitude'}, optional
        Overrides ``sc['controller']['kind']``. 'pid' is the cascaded PID
        baseline (position PID per slot and attitude PID); 'pid-attitude' keeps
        the consensus law and replaces only the attitude controller by the PID.
    plant_blocks : callable ``(sc, params, x0) -> Block``, optional
        Makes the plant (a block with ports ``f_t{i}``, ``torque{i}``,
        ``noise{i}``, ``disturbance{i}`` and ``state{i}``); default the
        vectorised Python fleet. The FMU plant plugs in here.

    Returns
    -------
    diagram, info
        ``info`` holds the topology, bounds, offsets and controller blocks.
    """
    kind = controller or sc["controller"]["kind"]
    outer_pid, inner_pid = kind == "pid", kind in ("pid", "pid-attitude")
    f, ref, dist, dt = sc["formation"], sc["reference"], sc["disturbance"], sc["dt"]
    n = f["agents"]
    p = sc["plant"]
    params = QuadrotorParams(**{k: p[k] for k in ("m", "Ixx", "Iyy", "Izz", "l", "C", "t_max",
                                                  "g")})
    topo = build_topology(f["topology"], n, f["leaders"], f["pinning"])
    offsets = np.array(f["offsets"], dtype=float)
    refblk = CircleReference("reference", ref["radius"] if ref["kind"] == "circle" else 0.0,
                             ref["period"], ref["altitude"])
    r0 = refblk.at(0.0)
    x0 = np.zeros((n, 12))
    x0[:, :3] = r0[:3] + offsets  # every agent starts in its slot, moving with the reference
    x0[:, 3:6] = r0[3:6]
    d = Diagram()
    d.add(refblk)
    d.add(Constant("psi_ref", [0.0]))
    plant = plant_blocks(sc, params, x0) if plant_blocks else \
        QuadrotorFleet("plant", n, params, x0, substeps=p["substeps"])
    d.add(plant)
    sr = f["sensing_range"] or None
    if not outer_pid:
        d.add(ConsensusLaw("law", topo, f["k1"], f["k2"], offsets,
                                 estimator_gain=f["estimator_gain"], sensing_range=sr))
        d.connect("reference.out", "law.reference")
    d.add(ConstantDisturbance("push", dist["constant"], t_start=dist["constant_start"]))
    ctrl_blocks = []
    for i in range(n):
        if outer_pid:
            slot = Constant(f"slot{i}", np.concatenate([offsets[i], np.zeros(6)]))
            d.add(slot)
            d.add(Sum(f"ref{i}", 9, "++"))
            d.connect("reference.out", f"ref{i}.in0")
            d.connect(f"slot{i}.out", f"ref{i}.in1")
            d.add(PositionPID(f"pos{i}", dt))
            d.connect(f"ref{i}.out", f"pos{i}.reference")
            d.connect(f"plant.state{i}", f"pos{i}.state")
        else:
            d.connect(f"plant.state{i}", f"law.state{i}")
        d.add(PositionLayer(f"layer{i}", params,
                            observer_bandwidth=f["observer_bandwidth"] or None))
        d.connect(f"pos{i}.accel" if outer_pid else f"law.accel{i}", f"layer{i}.accel")
        d.connect(f"plant.state{i}", f"layer{i}.state")
        d.connect("psi_ref.out", f"layer{i}.psi_ref")
        if inner_pid:
            ctrl = AttitudePID(f"ctrl{i}", params.inertia, dt, torque_max=torque_bounds(params))
        else:
            mpc, tube, _, _ = controllers(sc, params)
            ctrl = {"hybrid": lambda: HybridAttitude(f"ctrl{i}", mpc, tube, dt,
                                                      eps=sc["controller"]["eps"],
                                                      hysteresis=sc["controller"]["hysteresis"],
                                                      dwell=sc["controller"]["dwell"]),
                    "mpc": lambda: MPCAttitude(f"ctrl{i}", mpc, dt),
                    "tube": lambda: TubeAttitude(f"ctrl{i}", tube, dt)}[kind]()
        d.add(ctrl)
        ctrl_blocks.append(ctrl)
        d.connect(f"layer{i}.attitude_ref", f"ctrl{i}.attitude_ref")
        d.connect(f"plant.state{i}", f"ctrl{i}.state")
        faults = [RotorFault(ft["rotor"], ft["eta"], ft["t_start"]) for ft in sc["fault"]
                  if ft["agent"] == i]
        d.add(Mixer(f"mixer{i}", params, faults))
        d.connect(f"layer{i}.f_t", f"mixer{i}.f_t")
        d.connect(f"ctrl{i}.torque", f"mixer{i}.torque")
        d.connect(f"mixer{i}.f_t", f"plant.f_t{i}")
        d.connect(f"mixer{i}.torque", f"plant.torque{i}")
        d.add(WhiteNoise(f"noise{i}", dist["noise_sigma"], t_start=dist["noise_start"],
                         seed=sc["seed"] * 1000 + i))
        if any(dist["sine_amplitude"]):
            # noise + a high-frequency sinusoid on the attitude accelerations
            d.add(Sinusoid(f"sine{i}", dist["sine_amplitude"], dist["sine_frequency"],
                           t_start=dist["sine_start"]))
            d.add(Sum(f"attitude_dist{i}", 3, "++"))
            d.connect(f"noise{i}.out", f"attitude_dist{i}.in0")
            d.connect(f"sine{i}.out", f"attitude_dist{i}.in1")
            d.connect(f"attitude_dist{i}.out", f"plant.noise{i}")
        else:
            d.connect(f"noise{i}.out", f"plant.noise{i}")
        d.connect("push.out", f"plant.disturbance{i}")
    _, _, tau, du = controllers(sc, params)
    info = {"topology": topo, "params": params, "law": d.blocks.get("law"), "offsets": offsets, "controller": kind,
            "torque_bounds": tau, "dtorque_bounds": du, "controllers": ctrl_blocks,
            "reference": refblk}
    return d, info


if __name__ == "__main__":  # pragma: no cover - a demonstration
    from automaton import Master
    from studies.scenario import load_scenario

    sc = load_scenario("paper-nominal")
    diagram, info = build(sc)
    print(f"{len(diagram.blocks)} blocks, {len(diagram.connections)} connections")
    for c in diagram.connections[:12]:
        print("  ", c)
    tr = Master(diagram, sc["dt"], record=[f"plant.state{i}" for i in range(4)]).run(5.0)
    for i in range(4):
        print(f"agent {i} at t = 5 s:", np.round(tr[f"plant.state{i}"][-1, :3], 3))
