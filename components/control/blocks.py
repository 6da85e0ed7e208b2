"""Generic controller blocks for any plant (n states, m inputs), one or many.

Each block reads ``x`` (the state, or the error the controller regulates)
and, where configured, ``r`` (a state reference) and ``d`` (a disturbance
estimate), and writes the input ``u``. Built with ``instances=None`` the
ports are vectors, ``x`` (n,) and ``u`` (m,), for a single plant; built with
``instances=N`` they are ``(N, n)`` and ``(N, m)`` and one call serves N
identical plants (a fleet): one design, per-instance state.

* :class:`MPCController` - the linear MPC with hard bounds on u and du
  (:class:`~components.control.mpc.LinearMPC`).
* :class:`TubeController` - the tube-MPC: nominal MPC plus ancillary
  feedback (:class:`~components.control.tube.TubeMPC`).
* :class:`DisturbanceEstimator` - the estimate of a constant input
  disturbance that makes the MPC and the tube offset-free (their designs
  with ``E = B`` read it on their input ``d``).
* :class:`SwitchingController` - a :class:`~automaton.family.HybridFamily`
  whose modes are controller blocks: per instance the active block's input
  is applied. Transfer is bumpless: after every sample each controller's
  ``u_prev`` is set to the applied input, so the rate bound of the next
  active controller is measured from what the plant really got.

The blocks are discrete (``period``) and have direct feedthrough (u at t_k
depends on x at t_k). Each keeps per-instance counts of its solves by
status (``counts[:, s]`` for :data:`~components.control.mpc.UNCONSTRAINED`,
``OPTIMAL``, ``FALLBACK``).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
from hycosim.automaton.block import Block
from hycosim.automaton.exceptions import ParameterError, ShapeError
from hycosim.automaton.family import HybridFamily
from hycosim.automaton.hybrid import Edge
from hycosim.automaton.native import Frozen, accelerate, agree, choose, register
from hycosim.automaton.validate import as_array, positive_int

from .compiled import LIBRARY, QPTwin, fits
from .groups import TuningGroups, designs_of
from .kernels import ControlKernel, MPCKernel, MPCTwin, TubeKernel, TubeTwin
from .mpc import LinearMPC
from .tube import TubeMPC

__all__ = ["ControllerBlock", "MPCController", "TubeController", "SwitchingController",
           "DisturbanceEstimator"]

Index = slice | np.ndarray
_ALL = slice(None)


class ControllerBlock(Block):
    """Base class: ports, per-instance ``u_prev``, the control call.

    The block calls one kernel object (``_k``), through :meth:`serve`: by default
    :class:`~components.control.kernels.ControlKernel`, which runs the subclass's
    :meth:`_control` for a set of instances (a user's controller implements that);
    the MPC and the tube have kernel objects of their own (numpy references in
    :mod:`components.control.kernels`, compiled twins beside them).

    Parameters
    ----------
    name : str
    n, m : int
        State and input sizes.
    instances : int, optional
        ``None`` for one plant (vector ports) or N for a fleet ((N, k) ports).
    period : float, optional
        Sample period (the block is discrete).
    extra : mapping of str to int
        Further inputs (e.g. ``{"r": n}``), per instance.
    u0 : array (m,), optional
        The input applied before the first sample (``u_prev`` at t0), default 0.
    kernel : {'auto', 'c', 'numpy'}
        The compiled fast path (:mod:`components.control.compiled`) or numpy.
    """

    _kernel_name: str | None = None  # the accelerated kernel's name (HYCOSIM_KERNEL_OFF)

    def __init__(self, name: str, n: int, m: int, *, instances: int | None = None,
                 period: float | None = None, extra: Mapping[str, int] | None = None, u0=None,
                 kernel: str = "auto"):
        self._lib = choose(kernel, LIBRARY.load, self._kernel_name) if self._compiles() \
            else None
        # the batched QP of the rows that need it: compiled, or None (the numpy reference)
        self._qp = accelerate("qp", kernel, None) if self._compiles() else None
        self.batched = instances is not None
        self.N = positive_int("instances", instances) if self.batched else 1
        self.n, self.m = n, m
        ins = {"x": n, **(extra or {})}
        super().__init__(name, {p: self._port(k) for p, k in ins.items()}, {"u": self._port(m)},
                         feedthrough=True, period=period)
        self.u0 = np.zeros(m) if u0 is None else as_array("u0", u0, (m,))
        self.u_prev = np.tile(self.u0, (self.N, 1))
        self._counts = np.zeros((self.N, 3), dtype=np.int64)
        self._flip = 0
        self._lone: list | None = None  # the lone block's servers (see serve)
        self._n_fast = np.zeros(self.N, dtype=int)
        self._rows = np.arange(self.N)
        #: ``(t, instance, cause)`` of every fallback, projection, clip or softened plan, in
        #: order (causes: "solver failure", "infeasible tightened problem", "projection",
        #: "clip", "softened": a soft MPC's plan that leaves a state or output bound).
        self.events: list[tuple[float, int, str]] = []
        #: per instance, how many of its ``events`` are "softened" (what a run's summary
        #: counts per copy of a fleet, without a pass over every event per copy)
        self.softened = np.zeros(self.N, dtype=np.int64)
        #: the kernel object :meth:`serve` calls (a subclass with its own sets it)
        self._k: ControlKernel = ControlKernel(self)

    def _log(self, t: float, rows, cause: str) -> None:
        rows = np.atleast_1d(rows)
        self.events.extend((float(t), int(i), cause) for i in rows)
        if cause == "softened":
            np.add.at(self.softened, rows, 1)

    def _port(self, k: int):
        return (self.N, k) if self.batched else k

    @property
    def design_period(self) -> float | None:
        """The sample time the design was made for (its ``dt``), or None; the
        :class:`~automaton.master.Master` refuses to run the block at another one."""
        return None

    def _check_period(self) -> None:
        dt = self.design_period
        if dt is not None and self.period is not None and \
                abs(self.period - dt) > 1e-9 * dt:
            raise ParameterError(f"`period` of block {self.name!r} must be the sample time "
                                 f"its design was made for, dt = {dt!r} s; got {self.period!r} "
                                 f"s (design the controller for that period instead).")

    def _kernel(self, name: str, kernel: str, reference: ControlKernel):
        """The kernel object for ``reference``: its compiled twin where the block has
        the kernels (``_lib``), else ``reference``; a subclass that overrides
        ``_control`` alone gets the default kernel object, which runs it."""
        if not self._compiles():
            return ControlKernel(self)
        return reference if self._lib is None else accelerate(name, kernel, reference)

    @classmethod
    def _compiles(cls) -> bool:
        """Whether the class's compiled path is its own: the class that defines the
        ``_control`` or ``_reference`` in force defines ``_reference`` (a subclass that
        overrides ``_control`` alone runs its own numpy code)."""
        owner = next(c for c in cls.__mro__ if "_control" in c.__dict__ or
                     "_reference" in c.__dict__)
        return owner is not ControllerBlock and "_reference" in owner.__dict__

    def serve(self, modes: np.ndarray | None, code: int, outs) -> list:
        """The controller's one path: per output array of ``outs`` (N, m), a callable
        ``server(t)`` that writes the inputs of the instances whose entry of ``modes``
        (int64) is ``code`` (all for ``None``) into their rows of that array and
        advances their state (the kernel object's
        :meth:`~components.control.kernels.ControlKernel.server`, compiled or numpy); a
        switch serves each mode this way."""
        return [self._k.server(modes, code, U) for U in outs]

    #: the designs of the tuning groups (a subclass with designs sets them) and the groups
    #: (:class:`~components.control.groups.TuningGroups`; None: one design for all)
    designs: list = []
    groups: TuningGroups | None = None

    def parts(self, idx: Index) -> list[tuple]:
        """``(design, positions, instances)`` of each tuning group that ``idx`` meets
        (:meth:`TuningGroups.split <components.control.groups.TuningGroups.split>`): the
        positions index ``idx``'s rows, the instances are the group's; one part, the
        block's only design, without groups."""
        if self.groups is None:
            return [(self.designs[0] if self.designs else None, _ALL, idx)]
        return [(self.designs[g], pos, inst) for g, pos, inst in self.groups.split(idx)]

    def rows(self, port: str) -> np.ndarray:
        """Input ``port`` as an (N, k) view, batched or not."""
        return self.u[port].reshape(self.N, -1)

    def initialize(self, t0: float) -> None:
        self.u_prev[:] = self.u0
        self._counts[:] = 0
        self._n_fast[:] = 0
        self.events.clear()
        self.softened[:] = 0

    def output(self, t: float) -> None:
        if self._lone is None:  # made here: a subclass builds its buffers after __init__
            N, m = self.N, self.m
            self._lone = self.serve(None, 0, (np.zeros((N, m)), np.zeros((N, m))))
        self._flip ^= 1
        server = self._lone[self._flip]
        server(t)
        U = server.out
        self.u_prev[:] = U
        self.y["u"] = U if self.batched else U[0]

    def native_plan(self, h: float):
        """The lone block's part in a native step (:mod:`automaton.chain`): its compiled
        kernel object's ops (MPC, tube) into the output of each phase, then ``u_prev``;
        None where the kernel object has none (numpy, extra inputs)."""
        from hycosim.automaton.chain import Plan, copy_op

        make = getattr(self._k, "native_ops", None)
        if not self.batched or make is None or self._lone is None:
            return None
        f0 = self._flip
        outs = [self._lone[f0 ^ 1 ^ p].out for p in (0, 1)]
        ops = [make(None, 0, U) for U in outs]
        if any(o is None for o in ops):
            return None

        def sync(phase: int) -> None:
            self._flip = f0 ^ 1 ^ phase
            self.y["u"] = outs[phase]

        return Plan({"x": [self._k._b.X]}, [{"u": U} for U in outs],  # type: ignore[attr-defined]
                    tuple(o + [copy_op(U, self.u_prev)] for o, U in zip(ops, outs,
                                                                             strict=True)),
                    sync=sync)

    def _control(self, t: float, idx: Index) -> np.ndarray:
        """The inputs (k, m) of instances ``idx`` (a slice or index array) at ``t``;
        advances their controller state (a subclass without a kernel object of its own
        implements this)."""
        raise NotImplementedError

    def enter(self, idx: Index, t: float) -> None:
        """Instances ``idx`` become active (in a switching controller)."""

    def track(self, U: np.ndarray) -> None:
        """The input (N, m) really applied: the next rate bound is measured from it."""
        self.u_prev[...] = U

    def _count(self, idx: Index, status: np.ndarray) -> None:
        if not status.any():  # the common case: every row took the unconstrained path
            self._n_fast[idx] += 1
        else:  # every instance appears once in idx, so a fancy-indexed += counts correctly
            self._counts[self._rows[idx], status] += 1

    @property
    def counts(self) -> np.ndarray:
        """Solves per instance (N, 3) by status (unconstrained, optimal, fallback)."""
        c = self._counts.copy()
        c[:, 0] += self._n_fast
        return c

    def get_state(self):
        return (self.u_prev.copy(), self._counts.copy(), self._n_fast.copy(),
                self._solver_state())

    def set_state(self, state) -> None:
        u_prev, counts, fast, solver = state
        self.u_prev[:], self._counts[:], self._n_fast[:] = u_prev, counts, fast
        self._set_solver_state(solver)

    def _solver_state(self):
        return None

    def _set_solver_state(self, state) -> None:
        pass


class MPCController(ControllerBlock):
    """The linear MPC as a block: ``u = MPC(x, u_prev[, r, d])``.

    Parameters
    ----------
    name : str
    mpc : LinearMPC or sequence of LinearMPC
        The design (shared between instances and blocks), or one design per tuning
        group (with ``groups``). With ``mpc.reference`` the block has an input ``r``
        (n); with a disturbance input ``mpc.E`` an input ``d`` (nd).
    instances, period, u0 :
        As :class:`ControllerBlock`; ``u0`` must lie inside the input bounds.
    kernel : {'auto', 'c', 'numpy'}
        The fast path: compiled (:mod:`components.control.compiled`) or numpy.
    groups : sequence of int, optional
        Tuning groups (:class:`~components.control.groups.TuningGroups`): the instances
        of each design, in order; the designs must share their model's sizes, reference,
        disturbance input and sample time. Each group's instances get exactly what a
        block of its design alone would give them.
    """

    _kernel_name = "mpc"
    mpc = Frozen()  # its matrices are bound to the kernel's call

    def __init__(self, name: str, mpc: LinearMPC | Sequence[LinearMPC], *,
                 instances: int | None = None, period: float | None = None, u0=None,
                 kernel: str = "auto", groups: Sequence[int] | None = None):
        designs, tg = designs_of(mpc, LinearMPC, "mpc", groups, instances)
        first: LinearMPC = designs[0]
        _same_model(designs, "mpc")
        extra = {"r": first.n} if first.reference else {}
        if first.E is not None:
            extra["d"] = first.nd
        super().__init__(name, first.n, first.m, instances=instances, period=period,
                         extra=extra, u0=u0, kernel=kernel)
        for d in designs:
            if np.any(self.u0 < d.u_min) or np.any(self.u0 > d.u_max):
                raise ParameterError(f"`u0` must lie inside [u_min, u_max] = "
                                     f"[{d.u_min.tolist()}, {d.u_max.tolist()}]; got "
                                     f"{self.u0.tolist()}.")
        self.mpc = first
        #: the designs, one per tuning group (one without groups)
        self.designs = designs
        #: the tuning groups (None: one design for every instance)
        self.groups = tg
        self._check_period()
        self._extra = list(extra)
        self.plans = np.zeros((self.N, max(d.Nc * d.m for d in designs)))
        self.active = np.zeros((self.N, max(d.n_bounds for d in designs)),
                               dtype=np.int8)  # QP warm starts
        # (a design with state or output bounds: its rows in the box test and the QPs)
        if not all(fits(d, outputs=True) for d in designs):
            self._lib = self._qp = None
        self._k = self._kernel("mpc", kernel, self._reference())

    def _reference(self) -> ControlKernel:
        """The block's numpy kernel object (the compiled one's reference)."""
        return MPCKernel(self)

    @property
    def design_period(self) -> float | None:
        return self.mpc.dt

    def initialize(self, t0: float) -> None:
        super().initialize(t0)
        self.plans[:] = 0.0
        self.active[:] = 0
        for d in self.designs:
            d.backend.reset()

    def _solver_state(self):
        return self.plans.copy(), self.active.copy()

    def _set_solver_state(self, state) -> None:
        self.plans[:], self.active[:] = state


def _same_model(designs: list, name: str) -> None:
    """The designs of tuning groups must serve one plant model: the same state, input and
    disturbance sizes, reference and sample time."""
    first = designs[0]
    key = (first.n, first.m, first.nd, first.reference, first.dt)
    for g, d in enumerate(designs[1:], 1):
        if (d.n, d.m, d.nd, d.reference, d.dt) != key:
            raise ParameterError(f"`{name}`: every tuning group's design needs (n, m, nd, "
                                 f"reference, dt) = {key}; group {g} has "
                                 f"{(d.n, d.m, d.nd, d.reference, d.dt)}.")


class TubeController(ControllerBlock):
    """The tube-MPC as a block: ``u = v + K (x - z)``, nominal ``z+ = A z + B v``.

    Each instance starts its nominal system (``z := x``, ``v := u_prev``) at
    its first sample and whenever it becomes active in a switching controller.
    ``projected`` counts, per instance, the samples whose u had to be
    projected onto the hard bounds (a disturbance outside W). With
    ``tube.reference`` the block has an input ``r`` (n), with ``tube.E`` an
    input ``d`` (nd); such a design acts around its steady-state target and
    takes the numpy path (the compiled kernel has no target). ``kernel`` and
    ``groups`` (one tube per tuning group) as :class:`MPCController`.
    """

    _kernel_name = "tube"
    tube = Frozen()

    def __init__(self, name: str, tube: TubeMPC | Sequence[TubeMPC], *,
                 instances: int | None = None, period: float | None = None, u0=None,
                 kernel: str = "auto", groups: Sequence[int] | None = None):
        designs, tg = designs_of(tube, TubeMPC, "tube", groups, instances)
        first: TubeMPC = designs[0]
        _same_model(designs, "tube")
        if len({d.targets for d in designs}) > 1:
            raise ParameterError("`tube`: the tuning groups' tubes must all act around a "
                                 "target or none.")
        extra = {"r": first.n} if first.reference else {}
        if first.E is not None:
            extra["d"] = first.nd
        super().__init__(name, first.n, first.m, instances=instances, period=period, u0=u0,
                         extra=extra, kernel=kernel)
        self.tube = first
        #: the tubes, one per tuning group (one without groups)
        self.designs = designs
        #: the tuning groups (None: one tube for every instance)
        self.groups = tg
        self._check_period()
        N = self.N
        self.z, self.v = np.zeros((N, first.n)), np.zeros((N, first.m))
        self.plans = np.zeros((N, max(d.nominal.Nc * d.nominal.m for d in designs)))
        self.active = np.zeros((N, max(d.nominal.n_bounds for d in designs)),
                               dtype=np.int8)  # QP warm starts
        self.started = np.zeros(N, dtype=bool)
        self.projected = np.zeros(N, dtype=np.int64)
        self._first_call = True
        if not all(fits(d.nominal, d.n, d.m) for d in designs):
            self._lib = None  # the tube's step holds input boxes only: numpy's
            if not all(fits(d.nominal, outputs=True) for d in designs):
                self._qp = None  # (its QPs in one compiled call where they fit)
        if first.targets:
            self._lib = None
        self._k = self._kernel("tube", kernel, self._reference())

    def _reference(self) -> ControlKernel:
        """The block's numpy kernel object (the compiled one's reference)."""
        return TubeKernel(self)

    @property
    def design_period(self) -> float | None:
        return self.tube.dt

    def initialize(self, t0: float) -> None:
        super().initialize(t0)
        self.z[:], self.v[:], self.plans[:] = 0.0, 0.0, 0.0
        self.active[:] = 0
        self.started[:] = False
        self.projected[:] = 0
        self._first_call = True
        for d in self.designs:
            d.nominal.backend.reset()

    def enter(self, idx: Index, t: float) -> None:
        for tube, _, inst in self.parts(idx):
            if tube.targets:
                self.z[inst], self.v[inst] = tube.start_rows(
                    self.rows("x")[inst], self.u_prev[inst], *self._target_inputs(inst))
            else:  # start_rows, without its copies (a switch enters often)
                nom = tube.nominal
                self.z[inst] = self.rows("x")[inst]
                self.v[inst] = np.minimum(np.maximum(self.u_prev[inst], nom.u_min), nom.u_max)
        self.started[idx] = True

    def _target_inputs(self, idx: Index) -> tuple:
        """The estimate ``d`` and reference ``r`` rows of instances ``idx`` (None where
        the design has none)."""
        return (None if self.tube.E is None else self.rows("d")[idx],
                self.rows("r")[idx] if self.tube.reference else None)

    def _tightened_empty(self, X, U_prev, z, v, tube: TubeMPC | None = None) -> np.ndarray:
        """Rows whose tightened nominal problem has no solution: the first nominal move
        must put u = v + K (x - z) inside the hard bounds and v inside the tightened
        ones; later moves can always hold, so the problem is feasible iff that box is
        not empty (``tube``: the rows' group's, default the block's)."""
        tb = self.tube if tube is None else tube
        nom = tb.nominal
        Ke = (X - z) @ tb.K.T
        lo = np.maximum.reduce([np.maximum(tb.u_min, U_prev + tb.du_min) - Ke - v,
                                np.broadcast_to(nom.du_min, v.shape), nom.u_min - v])
        hi = np.minimum.reduce([np.minimum(tb.u_max, U_prev + tb.du_max) - Ke - v,
                                np.broadcast_to(nom.du_max, v.shape), nom.u_max - v])
        return (lo > hi + 1e-12).any(axis=1)

    def _solver_state(self):
        return (self.z.copy(), self.v.copy(), self.plans.copy(), self.started.copy(),
                self.projected.copy(), self.active.copy())

    def _set_solver_state(self, state) -> None:
        z, v, plans, started, projected, active = state
        self.active[:] = active
        self.z[:], self.v[:], self.plans[:] = z, v, plans
        self.started[:], self.projected[:] = started, projected
        self._first_call = True


class SwitchingController(HybridFamily):
    """Per instance, one of several controller blocks drives the plant.

    The modes are the controllers' names; an edge's guard reads the inputs
    as ``(N, k)`` rows (``u["x"]`` is the state of every instance) and returns
    one value per instance. When an instance enters a mode, that controller's
    :meth:`~ControllerBlock.enter` runs (the tube restarts its nominal system
    there). The applied input goes back to every controller (bumpless
    transfer), so the hard bound on du holds across a switch.

    Parameters
    ----------
    name : str
    controllers : mapping of str to ControllerBlock
        The modes; all with the same ports, instances and period.
    edges : sequence of Edge
        Guards ``(t, x, u) -> (N,)``, with the hysteresis and dwell of
        :class:`~automaton.hybrid.Edge`.
    init_mode : str or sequence of str
    max_jumps : int
    kernel : {'auto', 'c', 'numpy'}
        The family's round (see :class:`~automaton.family.HybridFamily`); the
        controllers' own choice decides their path.
    """

    #: the guard's threshold (rad; one per instance with tuning groups), set by the
    #: attitude factory (:func:`~components.quadrotor.attitude.attitude_switch`); a type
    #: only here
    eps: float | np.ndarray

    def __init__(self, name: str, controllers: Mapping[str, ControllerBlock],
                 edges: Sequence[Edge], init_mode: str | Sequence[str], *, max_jumps: int = 50,
                 kernel: str = "auto"):
        ctrls = dict(controllers)
        if not ctrls or not all(isinstance(c, ControllerBlock) for c in ctrls.values()):
            raise ParameterError("`controllers` must map mode names to ControllerBlock objects; "
                                 f"got {controllers!r}.")
        first = next(iter(ctrls.values()))
        for q, c in ctrls.items():
            if (c.inputs, c.outputs, c.period) != (first.inputs, first.outputs, first.period):
                raise ShapeError(f"controller {q!r} has ports {c.inputs} -> {c.outputs} and "
                                 f"period {c.period}; every controller of a switch needs "
                                 f"{first.inputs} -> {first.outputs} and period {first.period}.")
        super().__init__(name, first.N, list(ctrls), edges, init_mode, inputs=first.inputs,
                         outputs=first.outputs, feedthrough=True, period=first.period,
                         max_jumps=max_jumps, kernel=kernel)
        self.controllers = ctrls
        self._ctrl_list = list(ctrls.values())
        dts = {dt for c in self._ctrl_list if (dt := c.design_period) is not None}
        if len(dts) > 1:
            raise ParameterError(f"every controller of a switch needs one design sample time; "
                                 f"got dt = {sorted(dts)} s.")
        #: the controllers' design sample time (see ControllerBlock.design_period)
        self.design_period = dts.pop() if dts else None
        self.batched, self.N = first.batched, first.N
        for c in self._ctrl_list:
            c.u = self.u  # the controllers read the switch's inputs, wired by the master
        self._rows_view: dict[str, np.ndarray] = {}
        # Each controller writes its instances' rows of one output (two used in turn),
        # compiled or in numpy, each as its own kernel choice says.
        self._outs = (np.zeros((self.N, first.m)), np.zeros((self.N, first.m)))
        self._servers = [c.serve(self.mode_index, code, self._outs)
                         for code, c in enumerate(self._ctrl_list)]
        self._flip = 0

    def initialize(self, t0: float) -> None:
        super().initialize(t0)
        for c in self._ctrl_list:
            c.initialize(t0)  # each starts its instances at their first sample

    def settle(self, t: float) -> None:
        # Guards see every input as (N, k) rows, batched or not.
        self._rows_view = self.u if self.batched else \
            {p: v.reshape(self.N, -1) for p, v in self.u.items()}
        super().settle(t)

    def _guard_inputs(self):
        return self._rows_view

    def _entered(self, idx: np.ndarray, mode: str, t: float) -> None:
        self.controllers[mode].enter(idx, t)

    def _output(self, t: float) -> None:
        self._flip ^= 1
        for servers in self._servers:
            servers[self._flip](t)
        U = self._outs[self._flip]
        for c in self._ctrl_list:
            c.track(U)
        self.y["u"] = U if self.batched else U[0]

    def native_plan(self, h: float):
        """The switch's part in a native step (:mod:`automaton.chain`): the guards a
        switching law evaluates in Python, the family's compiled round (a jump: its
        records, resets and the entered controller's start in the round's handler), each
        controller's compiled ops for its mode's instances, then the applied input back to
        every controller; None where a controller has no compiled ops."""
        from hycosim.automaton.chain import Op, Plan, PyCall, copy_op

        if not self.batched or self._lib is None or set(self._norm_in) - {"x"}:
            return None
        makers: list[Any] = [getattr(c._k, "native_ops", None) for c in self._ctrl_list]
        if any(m is None for m in makers):
            return None
        f0 = self._flip
        outs = [self._outs[f0 ^ 1 ^ p] for p in (0, 1)]
        ops: list[list] = []
        def guards(t: float) -> None:  # a switching law's guards, Python's
            self._rows_view = self.u
            self._python_guards(t)

        for U in outs:
            mine: list = [PyCall(guards)] if self._py_guards else []
            mine += [Op(self._round, t_field="t", handler=self._native_round)]
            for code, make in enumerate(makers):
                got = make(self.mode_index, code, U)  # type: ignore[misc]
                if got is None:
                    return None
                mine += got
            mine += [copy_op(U, c.u_prev) for c in self._ctrl_list]  # type: ignore[misc]
            ops.append(mine)
        xs = [*self._norm_in.values(),
              *(c._k._b.X for c in self._ctrl_list)]  # type: ignore[attr-defined]

        def sync(phase: int) -> None:
            self._flip = f0 ^ 1 ^ phase
            self.y["u"] = outs[phase]
            self._rows_view = self.u

        return Plan({"x": xs}, tuple({"u": U} for U in outs), (ops[0], ops[1]), sync=sync)

    def _native_round(self, n: int, t: float) -> None:
        """A native step's round fired ``n`` instances (-1: a NaN guard): the rest of
        :meth:`HybridFamily.settle` for this instant, in Python (jump records, resets,
        entries, cascades)."""
        self._rows_view = self.u
        self._t = t
        self._settle_after(n, t)

    def get_state(self):
        return super().get_state(), [c.get_state() for c in self._ctrl_list]

    def set_state(self, state) -> None:
        base, inner = state
        super().set_state(base)
        for c, s in zip(self._ctrl_list, inner, strict=True):
            c.set_state(s)


class DisturbanceEstimator(Block):
    """Estimate of a constant input disturbance d in ``x+ = A x + B (u + d)``.

    With the full state measured, the augmented observer of offset-free MPC
    (state and disturbance, Pannocchia & Rawlings 2003) reduces to filtering
    the one-step prediction residual: ``d_raw = B^+ (x_k - A x_{k-1} - B
    u_{k-1})`` (least squares, exact when the disturbance enters through B)
    and ``d_k = d_{k-1} + gain (d_raw - d_{k-1})``, a first-order filter whose
    pole ``1 - gain`` trades noise rejection for speed. The estimate is
    updated in ``do_step`` from the samples up to ``t_k`` and read from
    ``t_{k+1}`` on, so the block has no direct feedthrough (no algebraic loop
    through the controller it feeds).

    Inputs ``x`` (n) and ``u`` (m, the applied input), output ``d`` (m); with
    ``instances = N`` (N, n), (N, m) -> (N, m).
    """

    def __init__(self, name: str, A, B, *, gain: float = 0.2, period: float | None = None,
                 instances: int | None = None):
        A = as_array("A", A)
        B = as_array("B", B, (A.shape[0], None))
        from hycosim.automaton.validate import in_range

        self.gain = in_range("gain", gain, 1e-12, 1.0)
        self.batched = instances is not None
        self.N = positive_int("instances", instances) if self.batched else 1
        n, m = B.shape

        def port(k):
            return (self.N, k) if self.batched else k

        super().__init__(name, {"x": port(n), "u": port(m)}, {"d": port(m)}, period=period)
        self._AT, self._BT = A.T.copy(), B.T.copy()
        self._Bpinv_T = np.linalg.pinv(B).T.copy()
        self.d = np.zeros((self.N, m))
        self._prev: tuple[np.ndarray, np.ndarray] | None = None

    def initialize(self, t0: float) -> None:
        self.d[:] = 0.0
        self._prev = None

    def output(self, t: float) -> None:
        self.y["d"] = self.d.copy() if self.batched else self.d[0].copy()

    def do_step(self, t: float, h: float) -> None:
        X = self.u["x"].reshape(self.N, -1)
        U = self.u["u"].reshape(self.N, -1)
        if self._prev is not None:
            xp, up = self._prev
            raw = (X - xp @ self._AT - up @ self._BT) @ self._Bpinv_T
            self.d += self.gain * (raw - self.d)
        self._prev = (X.copy(), U.copy())

    def get_state(self):
        return self.d.copy(), None if self._prev is None else (self._prev[0].copy(),
                                                                 self._prev[1].copy())

    def set_state(self, state) -> None:
        d, prev = state
        self.d[:] = d
        self._prev = None if prev is None else (prev[0].copy(), prev[1].copy())


def _selftest() -> None:
    """A fresh build of the controllers' kernels against numpy: the MPC and the tube,
    mostly on small errors (the unconstrained path), some large (bounds active, the
    batched QP)."""
    rng = np.random.default_rng(1)
    n, Ts, inertia = 4, 0.01, np.array([0.0075, 0.0075, 0.013])
    # a double integrator per axis, held over Ts (the quadrotor's attitude error model)
    A = np.block([[np.eye(3), Ts * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
    B = np.vstack([np.diag(0.5 * Ts ** 2 / inertia), np.diag(Ts / inertia)])
    kw: dict = dict(Np=6, Nc=3, Q=np.diag([100.0] * 3 + [1.0] * 3), R=0.1 * np.eye(3),
                    u_min=np.full(3, -0.08), u_max=np.full(3, 0.08), du_min=np.full(3, -0.01),
                    du_max=np.full(3, 0.01))
    mpc, tube = LinearMPC(A, B, **kw), TubeMPC(A, B, **kw, w_bar=np.full(6, 1e-5))
    agree(lambda k: MPCController("m", mpc, instances=n, period=Ts, kernel=k),
          lambda k: {"x": rng.normal(0, 2e-4, (n, 6)) * np.where(
              rng.random((n, 1)) < 0.3, 100.0, 1.0)}, 10, after=lambda b: b.plans)
    agree(lambda k: TubeController("t", tube, instances=n, period=Ts, kernel=k),
          lambda k: {"x": rng.normal(0, 0.02, (n, 6)) * np.where(
              rng.random((n, 1)) < 0.3, 30.0, 1.0)}, 10,
          after=lambda b: np.hstack([b.z, b.v, b.plans]))


register("mpc", LIBRARY, ["k_mpc_select"], "hycosim.components.control.kernels.MPCKernel",
         twin=MPCTwin, selftest=_selftest)
register("qp", LIBRARY, ["k_mpc_qp"], "hycosim.components.control.mpc.LinearMPC._active_set",
         twin=QPTwin)
register("tube", LIBRARY, ["k_tube_select"], "hycosim.components.control.kernels.TubeKernel",
         twin=TubeTwin)
