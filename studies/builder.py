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
from hycosim.components.control.blocks import DisturbanceEstimator, SwitchingController
from hycosim.components.formation.consensus import ConsensusLaw
from hycosim.components.formation.graph import build_topology
from hycosim.components.formation.reference import CircleReference, FormationSlots
from hycosim.components.quadrotor.allocation import ControlAllocator, RotorEfficiencyEstimator
from hycosim.components.quadrotor.attitude import AttitudeError, attitude_error_model
from hycosim.components.quadrotor.constants import DEFAULTS as QUADROTOR
from hycosim.components.quadrotor.disturbances import (
    ConstantDisturbance,
    Sinusoid,
    VertexSquareWave,
    WhiteNoise,
    most_sensitive_frequency,
)
from hycosim.components.quadrotor.mixer import CommandDelay, Mixer, RotorFault
from hycosim.components.quadrotor.pid import PositionPID
from hycosim.components.quadrotor.plant import QuadrotorFleet, QuadrotorParams
from hycosim.components.quadrotor.position import PositionLayer

from .controllers import Context, architecture
from .controllers.mpc import mpc_design
from .controllers.pid_attitude import matched_pid
from .controllers.tube import tube_of

if TYPE_CHECKING:
    from .scenario import Disturbance, Scenario

__all__ = ["build", "controllers", "LAYOUTS", "matched_pid", "RunInfo", "solver_counts",
           "tuning_key"]


@dataclass(frozen=True, eq=False)
class RunInfo:
    """What :func:`build` knows of a run beside its diagram, read by the run's summary,
    metrics, control report and figures (``studies.metrics``, ``studies.figures``). Every
    field has a default so a test can give only what the function it calls reads."""

    #: The graph the law uses (of all replicas), the slots (N, 3) and the number of agents
    #: of one copy: ``base`` is ``(topology, offsets, n)`` of a single formation.
    topology: Any = None
    params: QuadrotorParams = field(default_factory=QuadrotorParams)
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
    #: Tuning groups (``build(tunings=...)``): each group's scenario and the tube whose
    #: set its runs report; the copies are group-major (group g's seeds, in order).
    tunings: tuple = ()
    tubes: tuple = ()

LAYOUTS = ("fleet", "agents")


def controllers(sc: Scenario, params: QuadrotorParams):
    """The attitude MPC and tube-MPC designs of the scenario's ``[controller.mpc]`` and
    ``[controller.tube]``, and the torque and torque-rate bounds: ``(mpc, tube, tau, du)``
    (cached, :func:`studies.controllers.design`)."""
    ctx = Context(sc, params)
    tau, du = ctx.model.bounds()
    return ctx.design(mpc_design, "mpc"), tube_of(ctx), tau, du


def vertex_frequencies(sc: Scenario, params: QuadrotorParams) -> np.ndarray:
    """The vertex disturbance's switching frequency per axis (Hz): ``disturbance.
    vertex_frequency`` where set, else the MPC loop's most sensitive frequency, the peak
    gain from an attitude acceleration w to that axis's angle error under the MPC's
    unconstrained first move (:func:`~components.quadrotor.disturbances.
    most_sensitive_frequency`)."""
    from .controllers import design

    ctx = Context(sc, params)
    out = np.array(sc.disturbance.vertex_frequency, dtype=float)
    # the loop's own (a design of the MPC's table, cached: every copy of a batch, every
    # run of a sweep worker asks for the same thousands of resolvents)
    own = design(_sensitive_frequencies, ctx.settings("mpc"), ctx.model)
    return np.where(out > 0, out, own)


def _sensitive_frequencies(s, model) -> np.ndarray:
    """Per axis, the frequency (Hz) at which the MPC of ``s`` amplifies an attitude
    acceleration most (:func:`~components.quadrotor.disturbances.most_sensitive_frequency`)."""
    mpc = mpc_design(s, model)
    dt, m = model.dt, mpc.m
    out = np.zeros(3)
    for j in range(3):
        bw = np.zeros(6)
        bw[j], bw[3 + j] = 0.5 * dt ** 2, dt
        out[j] = most_sensitive_frequency(mpc.A, mpc.B, mpc.Kx[:m], mpc.Ku[:m], bw,
                                          np.eye(6)[j], dt)[0]
    return out


def _attitude_controller(name: str, sc: Scenario, params: QuadrotorParams,
                         instances: int | None, seeds=(), tunings=()) -> Block:
    """The attitude controller block of ``sc.controller.kind`` (its registered factory);
    ``tunings``: one scenario per tuning group, whose agents split ``seeds`` evenly."""
    arch = architecture(sc.controller.kind)
    seeds = tuple(seeds)
    groups: tuple = ()
    if tunings:
        k = len(seeds) // len(tunings)
        groups = tuple(Context(t, params, seeds[g * k:(g + 1) * k])
                       for g, t in enumerate(tunings))
    return arch.factory(Context(sc, params, seeds, groups), name, instances)


def tuning_key(sc: Scenario) -> str:
    """What of ``sc`` a fleet of tuning groups must share (:func:`build`'s ``tunings``):
    every key that changes a run but the controller's tables ``[controller.<kind>]``
    (the name and the seed change none)."""
    import json

    from .scenario import run_identity

    bare = dataclasses.replace(sc, controller=dataclasses.replace(sc.controller, tables={}))
    return json.dumps(run_identity(bare), sort_keys=True, default=str)


def _check_tunings(sc: Scenario, tunings, layout: str) -> tuple:
    """The tuning groups' scenarios, checked: one architecture that serves groups, the fleet
    layout, no sensing range, and nothing but the controller's tables apart."""
    from hycosim.automaton.exceptions import ParameterError

    tunings = tuple(tunings)
    arch = architecture(sc.controller.kind)
    if not tunings:
        raise ParameterError("`tunings` must hold at least one scenario; got none.")
    if not arch.groups:
        raise ParameterError(f"`tunings`: architecture {arch.kind!r} does not serve tuning "
                             f"groups (registered without groups=True); run its tunings one "
                             f"by one.")
    if layout != "fleet" or sc.formation.sensing_range:
        raise ParameterError("`tunings` (tuning groups in one fleet) needs layout='fleet' and "
                             f"no `formation.sensing_range`; got layout={layout!r}, "
                             f"sensing_range={sc.formation.sensing_range!r}.")
    key = tuning_key(sc)
    for g, t in enumerate(tunings):
        if t.controller.kind != sc.controller.kind or tuning_key(t) != key:
            raise ParameterError(f"`tunings`: scenario {g} differs from the base in more than "
                                 f"the controller's tables ([controller.<kind>]); tuning "
                                 f"groups share everything else.")
    return tunings


class _BurstNoise(WhiteNoise):
    """White noise on only during the first ``on`` s of every ``period`` s after its
    start (``disturbance.burst_period`` / ``burst_on``): bursts separated by calm."""

    def __init__(self, *args, period: float, on: float, **kw):
        super().__init__(*args, **kw)
        # not `period`: that is Block's sample period, and the master sampled the block
        # once per burst period (one noise sample held for 5 s)
        self.burst_period, self.burst_on = float(period), float(on)

    def _on(self, t: float) -> bool:
        return super()._on(t) \
            and (t - self.t_start + 1e-12) % self.burst_period < self.burst_on


def _noise(name: str, dist: Disturbance, **kw) -> WhiteNoise:
    if dist.burst_period:
        return _BurstNoise(name, dist.noise_sigma, t_start=dist.noise_start,
                           period=dist.burst_period, on=dist.burst_on, **kw)
    return WhiteNoise(name, dist.noise_sigma, t_start=dist.noise_start, **kw)


def build(sc: Scenario, *, plant_blocks=None, layout: str = "fleet",
          seeds=None, tunings=None) -> tuple[Diagram, RunInfo]:
    """Assemble the formation diagram of scenario ``sc``; the attitude controller is
    ``sc.controller.kind``'s (:mod:`studies.controllers`: its factory, its outer loop and
    how it is wired), e.g. 'pid', the cascaded PID baseline with a position PID per slot.

    Parameters
    ----------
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
    tunings : sequence of Scenario, optional
        Tuning groups: one scenario per group, each ``sc`` but for its controller's
        tables (:func:`tuning_key`), of an architecture registered with ``groups=True``.
        The fleet holds ``len(tunings) * len(seeds)`` copies, group-major: copy
        ``g * R + r`` is tuning ``g`` with seed ``seeds[r]``, as its own run would be.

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
    arch = architecture(sc.controller.kind)
    outer_pid = arch.outer == "position-pid"
    f, ref, dist = sc.formation, sc.reference, sc.disturbance
    n = f.agents
    p = sc.plant
    params = QuadrotorParams(**{k: getattr(p, k) for k in QUADROTOR})
    topo = build_topology(f.topology, n, f.leaders, f.pinning)
    offsets = np.array(f.offsets, dtype=float)
    base = (topo, offsets, n)
    seeds = [sc.seed] if seeds is None else [int(v) for v in seeds]
    tunings = () if tunings is None else _check_tunings(sc, tunings, layout)
    G = max(len(tunings), 1)
    if len(seeds) > 1 or seeds != [sc.seed]:
        from hycosim.automaton.exceptions import ParameterError
        if layout != "fleet" or f.sensing_range:
            raise ParameterError("`seeds` (replicas in one fleet) needs layout='fleet' and no "
                                 f"`formation.sensing_range`; got layout={layout!r}, "
                                 f"sensing_range={f.sensing_range!r}.")
    R = len(seeds) * G  # the copies: every tuning group's seeds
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
    faults: dict[int, list[RotorFault]] = {}
    n0 = base[2]
    for r in range(R):
        for ft in sc.fault:
            faults.setdefault(r * n0 + ft.agent, []).append(
                RotorFault(ft.rotor, ft.eta, ft.t_start))
    sine = any(dist.sine_amplitude)
    noise_seeds = [s * 1000 + i for _ in range(G) for s in seeds for i in range(n0)]
    d.add(ConstantDisturbance("push", dist.constant, t_start=dist.constant_start,
                              instances=n if fleet else None))
    if fleet:
        ctrl_blocks = [_wire(d, sc, params, arch, "", n, offsets, faults, sine, noise_seeds,
                             tunings)]
        d.connect("push.out", "plant.disturbance")
        record = {"reference": "reference.out", "state": "plant.state", "f_t": "mixer.f_t",
                  "torque": "mixer.torque", "thrusts": "mixer.thrusts",
                  "attitude_ref": "layer.attitude_ref", "torque_cmd": f"ctrl.{arch.command}"}
        if "feta" in d.blocks:
            record["eta_hat"] = "feta.eta"
    else:
        ctrl_blocks = [_wire(d, sc, params, arch, str(i), None, offsets, faults.get(i, ()),
                             sine, noise_seeds[i:i + 1]) for i in range(n)]
        for i in range(n):
            d.connect("push.out", f"plant.disturbance{i}")
        record = {"reference": "reference.out"}
        for i in range(n):
            record.update({f"agent{i}.state": f"plant.state{i}", f"agent{i}.f_t": f"mixer{i}.f_t",
                           f"agent{i}.torque": f"mixer{i}.torque",
                           f"agent{i}.thrusts": f"mixer{i}.thrusts",
                           f"agent{i}.attitude_ref": f"layer{i}.attitude_ref",
                           f"agent{i}.torque_cmd": f"ctrl{i}.{arch.command}"})
            if f"feta{i}" in d.blocks:
                record[f"agent{i}.eta_hat"] = f"feta{i}.eta"
    ctx = Context(sc, params, tuple(seeds))
    tau, du = ctx.model.bounds()
    tubes = tuple(arch.tube(Context(t, params)) if arch.tube else None for t in tunings)
    info = RunInfo(topology=topo, params=params, law=d.blocks.get("law"), offsets=offsets,
                   controller=arch.kind, torque_bounds=tau, dtorque_bounds=du,
                   controllers=ctrl_blocks, reference=refblk, layout=layout,
                   record=record, tube=arch.tube(ctx) if arch.tube else None,
                   seeds=seeds * G, base=base, slot_error_limit=f.slot_error_limit,
                   tunings=tunings, tubes=tubes)
    return d, info


def _wire(d: Diagram, sc, params, arch, ix: str, instances: int | None, offsets, faults,
          sine, seeds, tunings=()) -> Block:
    """Wire one group of agents and return its attitude controller: the whole fleet
    (``ix = ""``, ``instances = N``: blocks ``layer``, ``ctrl``... with (N, k) ports, the
    plant's and the law's ports ``state``, ``accel``...) or agent ``i`` (``ix = "i"``,
    ``instances = None``: blocks ``layer{i}``... with vector ports, the plant's and law's
    per-agent ports ``state{i}``, ``accel{i}``...). One wiring serves both layouts: a block's
    name and a per-agent port of the plant or the law are the base name plus ``ix``."""
    dist, dt, bw = sc.disturbance, sc.dt, sc.formation.observer_bandwidth or None
    state = f"plant.state{ix}"
    if arch.outer == "position-pid":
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
    ctrl = d.add(_attitude_controller(f"ctrl{ix}", sc, params, instances, seeds, tunings))
    if arch.feedback == "attitude":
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
    _allocation(d, sc, params, arch, ix, instances, faults)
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
        freq = vertex_frequencies(sc, params) if not tunings else np.repeat(
            [vertex_frequencies(t, params) for t in tunings], len(seeds) // len(tunings),
            axis=0)  # each tuning group's loop: its own most sensitive frequency
        d.add(VertexSquareWave(f"vertex{ix}", dist.tube_noise_bound, freq,
                               t_start=dist.vertex_start, instances=instances, **vertex_seeds))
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


def _allocation(d: Diagram, sc, params, arch, ix: str, instances: int | None, faults) -> None:
    """The wrench to ``mixer{ix}``: directly, or through the fault-aware allocator with the
    known efficiencies or with those estimated from a torque-disturbance estimate."""
    how, dt = sc.controller.allocation, sc.dt
    cmd = f"ctrl{ix}.{arch.command}"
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
            softened = getattr(c, "softened", None)
            if softened is not None:
                out["softened"] += int(softened[rows].sum())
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
