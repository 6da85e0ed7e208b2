"""The paper's formation as a block diagram, built block by block.

reference -> consensus law (neighbours through the graph) -> position layer
(thrust, desired attitude) -> attitude error -> attitude controller (hybrid
MPC/tube-MPC, MPC, tube or PID) -> mixer (rotor limits, faults) -> plant ->
back to the law and the controllers. Disturbances enter the plant: white
noise on the attitude accelerations (plus an optional sinusoid) and a
constant translational acceleration.

Two layouts of the same blocks:

``layout="fleet"`` (the default of ``hycosim run`` and the study)
    one block per stage, each serving all N agents through (N, k) ports: the
    controller is one switching controller family with a mode per agent.
``layout="agents"`` (the readable reference)
    one block per stage and agent (``layer0``, ``ctrl0``, ``mixer0``...), each
    with vector ports; the consensus law and the plant serve all agents.

Both give the same trace (a test checks it to 1e-9). This is how a user
writes their own study: each block is created and wired explicitly.
``python studies/builder.py`` builds the default scenario in
both layouts, runs 5 s and prints the wiring and the final positions.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from hycosim.automaton import Block, Constant, Diagram, Sum
from hycosim.automaton.hybrid import Edge
from hycosim.components.control.blocks import (
    DisturbanceEstimator,
    MPCController,
    SwitchingController,
    TubeController,
)
from hycosim.components.control.feedback import SaturatedFeedback
from hycosim.components.control.mpc import LinearMPC
from hycosim.components.control.tube import TubeMPC
from hycosim.components.formation.consensus import ConsensusLaw
from hycosim.components.formation.graph import build_topology
from hycosim.components.formation.reference import CircleReference, FormationSlots
from hycosim.components.quadrotor.allocation import ControlAllocator, RotorEfficiencyEstimator
from hycosim.components.quadrotor.attitude import (
    AttitudeError,
    attitude_error_model,
    attitude_switch,
)
from hycosim.components.quadrotor.constants import DEFAULTS as QUADROTOR
from hycosim.components.quadrotor.disturbances import (
    ConstantDisturbance,
    Sinusoid,
    VertexSquareWave,
    WhiteNoise,
    most_sensitive_frequency,
)
from hycosim.components.quadrotor.mixer import CommandDelay, Mixer, RotorFault
from hycosim.components.quadrotor.pid import AttitudePID, PositionPID
from hycosim.components.quadrotor.plant import QuadrotorFleet, QuadrotorParams, torque_bounds
from hycosim.components.quadrotor.position import PositionLayer

if TYPE_CHECKING:
    from .scenario import Scenario

__all__ = ["build", "controllers", "LAYOUTS", "matched_pid", "RunInfo", "solver_counts"]


@dataclass(frozen=True, eq=False)
class RunInfo:
    """What :func:`build` knows of a run beside its diagram, read by the run's summary,
    metrics, control report and figures (``studies.metrics``, ``studies.figures``). Every
    field has a default so a test can give only what the function it calls reads."""

    #: The graph the law uses (of all replicas), the slots (N, 3) and the number of agents
    #: of one copy: ``base`` is ``(topology, offsets, n)`` of a single formation.
    topology: Any = None
    params: QuadrotorParams | None = None
    #: The consensus law block (None for the cascaded PID, which has none).
    law: Any = None
    offsets: Any = None
    #: The attitude controller's kind.
    controller: str = ""
    torque_bounds: Any = None
    dtorque_bounds: Any = None
    #: The attitude controller blocks (one for the fleet layout, one per agent else).
    controllers: list = field(default_factory=list)
    reference: Any = None
    layout: str = "fleet"
    #: alias -> 'block.port' of the signals a run records.
    record: dict = field(default_factory=dict)
    tube: Any = None
    seeds: list = field(default_factory=list)
    base: tuple = ()
    #: ``formation.slot_error_limit`` (m).
    slot_error_limit: float = 5.0
    #: The rows of one replica in a batch of seeds (all rows for a single run).
    rows: slice = field(default_factory=lambda: slice(None))

LAYOUTS = ("fleet", "agents")
_DESIGNS: dict[tuple, tuple] = {}


def controllers(sc: Scenario, params: QuadrotorParams):
    """The attitude MPC and tube-MPC designs from the scenario's numbers, and the
    torque and torque-rate bounds: ``(mpc, tube, tau, du)``.

    Identical agents share one design; it is cached by the numbers it depends
    on, so a sweep worker designs once for all its runs (the blocks keep the
    per-agent state and start every run cold).
    """
    c, dist, dt = sc.controller, sc.disturbance, sc.dt
    keys = ("Np", "Nc", "q_angle", "q_rate", "r_rate", "lqr_q_angle", "lqr_q_rate", "lqr_r",
            "solver", "offset_free", "angle_bound", "rate_bound")
    key = (params, dt, tuple(getattr(c, k) for k in keys), tuple(c.du_max),
           tuple(dist.tube_noise_bound))
    if key not in _DESIGNS:
        A, B = attitude_error_model(params.inertia, dt)
        Q = np.diag([c.q_angle] * 3 + [c.q_rate] * 3)
        R = c.r_rate * np.eye(3)
        tau = torque_bounds(params)
        du = np.array(c.du_max, dtype=float)
        # Offset-free: the designs predict with the estimated torque disturbance (E = B).
        bounds = dict(Np=c.Np, Nc=c.Nc, Q=Q, R=R, u_min=-tau, u_max=tau, du_min=-du,
                      du_max=du, solver=c.solver, E=B if c.offset_free else None, dt=dt)
        # State bounds (0 = none): soft with the exact penalty for the MPC, hard for the tube.
        xb = np.array(list(c.angle_bound) + list(c.rate_bound), dtype=float)
        xb = np.where(xb > 0, xb, np.inf)
        states = {} if np.isinf(xb).all() else {"x_min": -xb, "x_max": xb}
        mpc = LinearMPC(A, B, **bounds, **states, soft=bool(states))
        n_bar = np.array(dist.tube_noise_bound, dtype=float)
        w_bar = np.concatenate([0.5 * dt ** 2 * n_bar, dt * n_bar])
        Qk = np.diag([c.lqr_q_angle] * 3 + [c.lqr_q_rate] * 3)
        tube = TubeMPC(A, B, **bounds, **states, w_bar=w_bar, Qk=Qk, Rk=c.lqr_r * np.eye(3))
        _DESIGNS[key] = (mpc, tube, tau, du)
    return _DESIGNS[key]


def vertex_frequencies(sc: Scenario, params: QuadrotorParams) -> np.ndarray:
    """The vertex disturbance's switching frequency per axis (Hz): ``disturbance.
    vertex_frequency`` where set, else the MPC loop's most sensitive frequency, the peak
    gain from an attitude acceleration w to that axis's angle error under the MPC's
    unconstrained first move (:func:`~components.quadrotor.disturbances.
    most_sensitive_frequency`)."""
    mpc = controllers(sc, params)[0]
    dt, m = sc.dt, mpc.m
    out = np.array(sc.disturbance.vertex_frequency, dtype=float)
    for j in range(3):
        if out[j] > 0:
            continue
        bw = np.zeros(6)
        bw[j], bw[3 + j] = 0.5 * dt ** 2, dt
        out[j] = most_sensitive_frequency(mpc.A, mpc.B, mpc.Kx[:m], mpc.Ku[:m], bw,
                                          np.eye(6)[j], dt)[0]
    return out


def matched_pid(K, inertia) -> tuple[np.ndarray, np.ndarray]:
    """The attitude PID's ``(omega, zeta)`` per axis whose proportional and derivative
    gains equal the tube's ancillary feedback ``u = K x`` (K is 3 x 6, x = [angles,
    rates]): kp = -K[a, a] = I omega^2 and kd = -K[a, 3 + a] = 2 zeta omega I, so the
    PID closes the same PD loop around the same double integrator I e'' = tau and has
    the same closed-loop bandwidth (its integral adds a slow pole and a zero).
    """
    I = np.asarray(inertia, dtype=float)
    kp, kd = -np.diag(K[:, :3]), -np.diag(K[:, 3:])
    omega = np.sqrt(kp / I)
    return omega, kd / (2.0 * omega * I)


def _attitude_controller(kind: str, name: str, sc: Scenario, params: QuadrotorParams,
                         instances: int | None, seeds=()):
    dt, c = sc.dt, sc.controller
    mpc, tube, tau, du = controllers(sc, params)
    if kind in ("pid", "pid-attitude"):
        gains = {} if c.pid_tuning == "default" else \
            dict(zip(("omega", "zeta"), matched_pid(tube.K, params.inertia), strict=True))
        if c.pid_omega:
            gains = {"omega": c.pid_omega}
        return AttitudePID(name, params.inertia, dt, torque_max=torque_bounds(params),
                           instances=instances, **gains)
    if kind in ("lqr", "pd"):  # saturated linear feedback on xi, clipped onto both bounds
        I = params.inertia
        K = tube.K if kind == "lqr" else -np.hstack(
            [np.diag(I * c.pd_omega ** 2), np.diag(2.0 * c.pd_zeta * c.pd_omega * I)])
        return SaturatedFeedback(name, K, -tau, tau, -du, du, instances=instances, period=dt)
    if kind == "hybrid" and c.switching != "error":
        return _switching_law(name, sc, mpc, tube, instances, seeds)
    if kind == "hybrid":
        return attitude_switch(name, mpc, tube, dt, eps=c.eps, hysteresis=c.hysteresis,
                               dwell=c.dwell, dwell_edges=c.dwell_edges,
                               instances=instances)
    if kind == "mpc":
        return MPCController(name, mpc, instances=instances, period=dt)
    return TubeController(name, tube, instances=instances, period=dt)


def _switching_law(name: str, sc: Scenario, mpc, tube, instances, seeds) -> SwitchingController:
    """The hybrid MPC/TUBE with one of the alternative laws of ``controller.switching``
    (:mod:`components.control.switching_laws`) in place of the paper's error guard."""
    from hycosim.components.control.switching_laws import (
        ConstraintActivityGuard,
        DisturbanceGuard,
        RandomShareGuard,
    )

    c, dt = sc.controller, sc.dt
    ctrls = {"MPC": MPCController(f"{name}_mpc", mpc, instances=instances, period=dt),
             "TUBE": TubeController(f"{name}_tube", tube, instances=instances, period=dt)}
    level, law = c.switch_level, c.switching
    if law == "random":  # each agent's schedule from its noise seed: paired across controllers
        guard = RandomShareGuard(level, c.switch_period, [s + 7 for s in seeds],
                                 sc.duration)
        band, dwell = 0.0, 0.0
    else:
        guard = ConstraintActivityGuard(mpc, ctrls["MPC"], level) if law == "constraint" else \
            DisturbanceGuard(mpc.A, mpc.B, tube.w_bar, ctrls["MPC"], level, dt)
        band, dwell = 0.1 * level, c.dwell
    edges = [Edge("MPC", "TUBE", guard, +1, hysteresis=band, dwell=dwell, name="mpc_to_tube"),
             Edge("TUBE", "MPC", guard, -1, hysteresis=band, dwell=dwell, name="tube_to_mpc")]
    return SwitchingController(name, ctrls, edges, "MPC")


class _BurstNoise(WhiteNoise):
    """White noise on only during the first ``on`` s of every ``period`` s after its
    start (``disturbance.burst_period`` / ``burst_on``): bursts separated by calm."""

    def __init__(self, *args, period: float, on: float, **kw):
        super().__init__(*args, **kw)
        self.period, self.on = period, on

    def _on(self, t: float) -> bool:
        return super()._on(t) and (t - self.t_start + 1e-12) % self.period < self.on


def _noise(name: str, dist: dict, **kw) -> WhiteNoise:
    if dist.burst_period:
        return _BurstNoise(name, dist.noise_sigma, t_start=dist.noise_start,
                           period=dist.burst_period, on=dist.burst_on, **kw)
    return WhiteNoise(name, dist.noise_sigma, t_start=dist.noise_start, **kw)


def build(sc: Scenario, *, controller: str | None = None, plant_blocks=None,
          layout: str = "fleet", seeds=None) -> tuple[Diagram, RunInfo]:
    """Assemble the formation diagram of scenario ``sc``.

    Parameters
    ----------
    controller : {'hybrid', 'mpc', 'tube', 'pid', 'pid-attitude', 'lqr', 'pd'}, optional
        Overrides ``sc.controller.kind``. 'pid' is the cascaded PID
        baseline (position PID per slot and attitude PID); 'pid-attitude' keeps
        the consensus law and replaces only the attitude controller by the PID.
    plant_blocks : callable ``(sc, params, x0, array_ports) -> Block``, optional
        Makes the plant: with ``array_ports`` a block with inputs ``f_t`` (N, 1),
        ``torque``, ``noise``, ``disturbance`` (N, 3) and output ``state`` (N, 12),
        else ports ``f_t{i}``, ``torque{i}``, ``noise{i}``, ``disturbance{i}`` and
        ``state{i}`` per agent; default the vectorised Python fleet. The FMU
        plant plugs in here.
    layout : {'fleet', 'agents'}
    seeds : sequence of int, optional
        Replicas: one fleet of ``R = len(seeds)`` independent copies of the
        formation (a block-diagonal graph, each copy's noise from its own seed,
        faults in every copy), for Monte Carlo in one run. Needs the fleet layout
        and no sensing range (copies would see each other).

    Returns
    -------
    diagram, info
        ``info`` (:class:`RunInfo`) holds the topology, bounds, offsets, the attitude
        controller blocks, the consensus law, the layout and ``record``: alias ->
        'block.port' of the signals a run records (per agent, or for the fleet as (N, k)).
    """
    if layout not in LAYOUTS:
        from hycosim.automaton.exceptions import ParameterError, did_you_mean
        raise ParameterError(f"`layout` must be one of {LAYOUTS}; got {layout!r}"
                             f"{did_you_mean(str(layout), LAYOUTS)}.")
    kind = controller or sc.controller.kind
    outer_pid = kind == "pid"
    f, ref, dist = sc.formation, sc.reference, sc.disturbance
    n = f.agents
    p = sc.plant
    params = QuadrotorParams(**{k: getattr(p, k) for k in QUADROTOR})
    topo = build_topology(f.topology, n, f.leaders, f.pinning)
    offsets = np.array(f.offsets, dtype=float)
    base = (topo, offsets, n)
    seeds = [sc.seed] if seeds is None else [int(v) for v in seeds]
    if len(seeds) > 1 or seeds != [sc.seed]:
        from hycosim.automaton.exceptions import ParameterError
        if layout != "fleet" or f.sensing_range:
            raise ParameterError("`seeds` (replicas in one fleet) needs layout='fleet' and no "
                                 f"`formation.sensing_range`; got layout={layout!r}, "
                                 f"sensing_range={f.sensing_range!r}.")
    R = len(seeds)
    if R > 1:  # R independent copies: block-diagonal graph, tiled slots
        from hycosim.components.formation.graph import Topology
        topo = Topology(np.kron(np.eye(R), topo.adjacency), np.tile(topo.pinning, R),
                        topo.directed, f"{topo.name} x{R}")
        offsets = np.tile(offsets, (R, 1))
        n = n * R
    refblk = CircleReference("reference", ref.radius if ref.kind == "circle" else 0.0,
                             ref.period, ref.altitude)
    r0 = refblk.at(0.0)
    x0 = np.zeros((n, 12))
    x0[:, :3] = r0[:3] + offsets  # every agent starts in its slot, moving with the reference
    x0[:, 3:6] = r0[3:6]
    fleet = layout == "fleet"
    d = Diagram()
    d.add(refblk)
    d.add(Constant("psi_ref", [0.0]))
    # model mismatch: the plant's true inertia (the controllers keep the nominal params)
    true = params if tuple(p.inertia_scale) == (1.0, 1.0, 1.0) else dataclasses.replace(
        params, **{k: getattr(params, k) * s for k, s in zip(("Ixx", "Iyy", "Izz"),
                                                             p.inertia_scale, strict=True)})
    plant = plant_blocks(sc, true, x0, fleet) if plant_blocks else \
        QuadrotorFleet("plant", n, true, x0, substeps=p.substeps, array_ports=fleet)
    d.add(plant)
    if not outer_pid:
        d.add(ConsensusLaw("law", topo, f.k1, f.k2, offsets,
                           estimator_gain=f.estimator_gain,
                           sensing_range=f.sensing_range or None, array_ports=fleet))
        d.connect("reference.out", "law.reference")
    faults = {}
    n0 = base[2]
    for r in range(R):
        for ft in sc.fault:
            faults.setdefault(r * n0 + ft.agent, []).append(
                RotorFault(ft.rotor, ft.eta, ft.t_start))
    sine = any(dist.sine_amplitude)
    noise_seeds = [s * 1000 + i for s in seeds for i in range(n0)]
    push = dict(t_start=dist.constant_start, instances=n if fleet else None)
    d.add(ConstantDisturbance("push", dist.constant, **push))
    if fleet:
        ctrl_blocks = [_wire(d, sc, params, kind, "", n, offsets, faults, sine, noise_seeds)]
        d.connect("push.out", "plant.disturbance")
        record = {"reference": "reference.out", "state": "plant.state", "f_t": "mixer.f_t",
                  "torque": "mixer.torque", "thrusts": "mixer.thrusts",
                  "attitude_ref": "layer.attitude_ref", "torque_cmd": f"ctrl.{_cmd(kind)}"}
        if "feta" in d.blocks:
            record["eta_hat"] = "feta.eta"
    else:
        ctrl_blocks = [_wire(d, sc, params, kind, str(i), None, offsets, faults.get(i, ()),
                             sine, noise_seeds[i:i + 1]) for i in range(n)]
        for i in range(n):
            d.connect("push.out", f"plant.disturbance{i}")
        record = {"reference": "reference.out"}
        for i in range(n):
            record.update({f"agent{i}.state": f"plant.state{i}", f"agent{i}.f_t": f"mixer{i}.f_t",
                           f"agent{i}.torque": f"mixer{i}.torque",
                           f"agent{i}.thrusts": f"mixer{i}.thrusts",
                           f"agent{i}.attitude_ref": f"layer{i}.attitude_ref",
                           f"agent{i}.torque_cmd": f"ctrl{i}.{_cmd(kind)}"})
            if f"feta{i}" in d.blocks:
                record[f"agent{i}.eta_hat"] = f"feta{i}.eta"
    _, tube, tau, du = controllers(sc, params)
    info = RunInfo(topology=topo, params=params, law=d.blocks.get("law"), offsets=offsets,
                   controller=kind, torque_bounds=tau, dtorque_bounds=du,
                   controllers=ctrl_blocks, reference=refblk, layout=layout,
                   record=record, tube=tube if kind in ("hybrid", "tube") else None,
                   seeds=seeds, base=base, slot_error_limit=f.slot_error_limit)
    return d, info


def _cmd(kind: str) -> str:
    return "torque" if kind in ("pid", "pid-attitude") else "u"


def _wire(d: Diagram, sc, params, kind, ix: str, instances: int | None, offsets, faults,
          sine, seeds) -> Block:
    """Wire one group of agents and return its attitude controller: the whole fleet
    (``ix = ""``, ``instances = N``: blocks ``layer``, ``ctrl``... with (N, k) ports, the
    plant's and the law's ports ``state``, ``accel``...) or agent ``i`` (``ix = "i"``,
    ``instances = None``: blocks ``layer{i}``... with vector ports, the plant's and law's
    per-agent ports ``state{i}``, ``accel{i}``...). One wiring serves both layouts: a block's
    name and a per-agent port of the plant or the law are the base name plus ``ix``."""
    dist, dt, bw = sc.disturbance, sc.dt, sc.formation.observer_bandwidth or None
    state = f"plant.state{ix}"
    if kind == "pid":
        if instances is None:  # the agent's slot: the reference moved by its offset
            d.add(Constant(f"slot{ix}", np.concatenate([offsets[int(ix)], np.zeros(6)])))
            d.add(Sum(f"ref{ix}", 9, "++"))
            d.connect("reference.out", f"ref{ix}.in0")
            d.connect(f"slot{ix}.out", f"ref{ix}.in1")
            slots = f"ref{ix}.out"
        else:
            d.add(FormationSlots("slots", offsets))
            d.connect("reference.out", "slots.reference")
            slots = "slots.slots"
        d.add(PositionPID(f"pos{ix}", dt, instances=instances))
        d.connect(slots, f"pos{ix}.reference")
        d.connect(state, f"pos{ix}.state")
        accel = f"pos{ix}.accel"
    else:
        d.connect(state, f"law.state{ix}")
        accel = f"law.accel{ix}"
    d.add(PositionLayer(f"layer{ix}", params, observer_bandwidth=bw, instances=instances))
    d.connect(accel, f"layer{ix}.accel")
    d.connect(state, f"layer{ix}.state")
    d.connect("psi_ref.out", f"layer{ix}.psi_ref")
    ctrl = d.add(_attitude_controller(kind, f"ctrl{ix}", sc, params, instances, seeds))
    if kind in ("pid", "pid-attitude"):
        d.connect(f"layer{ix}.attitude_ref", f"ctrl{ix}.attitude_ref")
        d.connect(state, f"ctrl{ix}.state")
    else:
        d.add(AttitudeError(f"err{ix}", dt, instances=instances))
        d.connect(f"layer{ix}.attitude_ref", f"err{ix}.attitude_ref")
        d.connect(state, f"err{ix}.state")
        d.connect(f"err{ix}.xi", f"ctrl{ix}.x")
        _estimator(d, sc, params, ix, instances)
    d.add(Mixer(f"mixer{ix}", params, faults, motor_tau=sc.plant.rotor_lag or None,
                instances=instances))
    _allocation(d, sc, params, kind, ix, instances, faults)
    d.connect(f"mixer{ix}.f_t", f"plant.f_t{ix}")
    d.connect(f"mixer{ix}.torque", f"plant.torque{ix}")
    noise_seeds = {"seed": seeds[0]} if instances is None else {"seeds": seeds}
    d.add(_noise(f"noise{ix}", dist, instances=instances, **noise_seeds))
    noise = f"noise{ix}.out"
    if dist.vertex:  # + W's worst case: its vertices at the MPC loop's most sensitive rate
        # its phases from the noise seeds, offset (paired across controllers, apart from noise)
        vertex_seeds = {"seed": seeds[0] + 11} if instances is None else \
            {"seeds": [v + 11 for v in seeds]}
        shape = 3 if instances is None else (instances, 3)
        d.add(VertexSquareWave(f"vertex{ix}", dist.tube_noise_bound,
                               vertex_frequencies(sc, params), t_start=dist.vertex_start,
                               instances=instances, **vertex_seeds))
        d.add(Sum(f"vertex_dist{ix}", shape, "++"))
        d.connect(noise, f"vertex_dist{ix}.in0")
        d.connect(f"vertex{ix}.out", f"vertex_dist{ix}.in1")
        noise = f"vertex_dist{ix}.out"
    if sine:  # noise + a high-frequency sinusoid on the attitude accelerations
        shape = 3 if instances is None else (instances, 3)
        d.add(Sinusoid(f"sine{ix}", dist.sine_amplitude, dist.sine_frequency,
                       t_start=dist.sine_start, instances=instances))
        d.add(Sum(f"attitude_dist{ix}", shape, "++"))
        d.connect(noise, f"attitude_dist{ix}.in0")
        d.connect(f"sine{ix}.out", f"attitude_dist{ix}.in1")
        noise = f"attitude_dist{ix}.out"
    d.connect(noise, f"plant.noise{ix}")
    return ctrl


def _allocation(d: Diagram, sc, params, kind, ix: str, instances: int | None, faults) -> None:
    """The wrench to ``mixer{ix}``: directly, or through the fault-aware allocator with the
    known efficiencies or with those estimated from a torque-disturbance estimate."""
    how, dt = sc.controller.allocation, sc.dt
    cmd = f"ctrl{ix}.{_cmd(kind)}"
    if sc.plant.input_delay:  # model mismatch: the torque command a sample late
        d.add(CommandDelay(f"delay{ix}", 3 if instances is None else (instances, 3), period=dt))
        d.connect(cmd, f"delay{ix}.in")
        cmd = f"delay{ix}.out"
    if how == "none":
        d.connect(f"layer{ix}.f_t", f"mixer{ix}.f_t")
        d.connect(cmd, f"mixer{ix}.torque")
        return
    alloc = f"alloc{ix}"
    d.add(ControlAllocator(alloc, params, faults if how == "known" else None,
                           instances=instances))
    d.connect(f"layer{ix}.f_t", f"{alloc}.f_t")
    d.connect(cmd, f"{alloc}.torque")
    d.connect(f"{alloc}.f_t", f"mixer{ix}.f_t")
    d.connect(f"{alloc}.torque", f"mixer{ix}.torque")
    if how == "estimated":
        if f"err{ix}" not in d.blocks:  # the PID has no error block: one for the estimator
            d.add(AttitudeError(f"err{ix}", dt, instances=instances))
            d.connect(f"layer{ix}.attitude_ref", f"err{ix}.attitude_ref")
            d.connect(f"plant.state{ix}", f"err{ix}.state")
        A, B = attitude_error_model(params.inertia, dt)
        d.add(DisturbanceEstimator(f"fdist{ix}", A, B, gain=sc.controller.estimator_gain,
                                   period=dt, instances=instances))
        d.connect(f"err{ix}.xi", f"fdist{ix}.x")
        d.connect(cmd, f"fdist{ix}.u")
        d.add(RotorEfficiencyEstimator(f"feta{ix}", params, period=dt, instances=instances))
        d.connect(f"fdist{ix}.d", f"feta{ix}.d")
        d.connect(f"{alloc}.f_t", f"feta{ix}.f_t")
        d.connect(f"{alloc}.torque", f"feta{ix}.torque")
        d.connect(f"feta{ix}.eta", f"{alloc}.eta")


def _estimator(d: Diagram, sc, params, i: str, instances: int | None) -> None:
    """With ``controller.offset_free``: the torque disturbance estimate fed to ``ctrl{i}.d``."""
    c = sc.controller
    if not c.offset_free:
        return
    A, B = attitude_error_model(params.inertia, sc.dt)
    d.add(DisturbanceEstimator(f"dist{i}", A, B, gain=c.estimator_gain, period=sc.dt,
                               instances=instances))
    d.connect(f"err{i}.xi", f"dist{i}.x")
    d.connect(f"ctrl{i}.u", f"dist{i}.u")
    d.connect(f"dist{i}.d", f"ctrl{i}.d")


def solver_counts(blocks, rows=slice(None)) -> dict:
    """Solves of the attitude controllers by outcome, summed over agents (the fleet's
    instances ``rows``): on the unconstrained path, QPs solved, fallbacks, tube inputs
    projected onto the hard bounds, and soft-MPC plans that left a state bound (0 for
    the PID)."""
    from hycosim.components.control.mpc import FALLBACK, OPTIMAL, UNCONSTRAINED

    out = {"unconstrained": 0, "qp": 0, "fallbacks": 0, "tube_inputs_projected": 0,
           "softened": 0}
    for b in blocks:
        inner = b.controllers.values() if isinstance(b, SwitchingController) else [b]
        for c in inner:
            counts = getattr(c, "counts", None)
            if counts is None:
                continue
            counts = counts[rows]
            out["unconstrained"] += int(counts[:, UNCONSTRAINED].sum())
            out["qp"] += int(counts[:, OPTIMAL].sum() + counts[:, FALLBACK].sum())
            out["fallbacks"] += int(counts[:, FALLBACK].sum())
            out["tube_inputs_projected"] += int(getattr(c, "projected",
                                                        np.zeros(len(c.counts)))[rows].sum())
            # plans of the soft MPC that left a state bound (its hard problem infeasible)
            mine = np.zeros(len(c.counts), dtype=bool)
            mine[rows] = True
            out["softened"] += sum(1 for _, i, cause in getattr(c, "events", ())
                                   if cause == "softened" and mine[i])
    out["solves"] = out["unconstrained"] + out["qp"]
    return out


#: Public aliases for other studies modules (studies.controller_fmu builds the same loop).
attitude_controller, estimator = _attitude_controller, _estimator


if __name__ == "__main__":  # pragma: no cover - a demonstration
    from hycosim.automaton import Master
    from hycosim.studies.scenario import load_scenario

    sc = load_scenario("paper-nominal")
    for lay in LAYOUTS:
        diagram, info = build(sc, layout=lay)
        print(f"{lay}: {len(diagram.blocks)} blocks, {len(diagram.connections)} connections")
        for c in diagram.connections[:8]:
            print("  ", c)
        tr = Master(diagram, sc.dt, record=info.record).run(5.0)
        pos = tr["state"][-1, :, :3] if lay == "fleet" else \
            np.array([tr[f"agent{i}.state"][-1, :3] for i in range(4)])
        print("  positions at t = 5 s:", np.round(pos, 3).tolist())
