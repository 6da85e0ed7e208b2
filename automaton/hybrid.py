"""Hybrid I/O automata H = (Q, X, U, Y, Init) as co-simulation blocks.

Q is a set of :class:`Mode` (each with its flow or update, output map,
invariant and the inner blocks it activates), X = R^n the continuous state,
U and Y the input and output ports, Init the initial mode and state. Edges
(:class:`Edge`) carry a guard, a direction, a reset map, a priority, a
hysteresis band and a minimum dwell time.

Semantics
---------
Guards. A guard is a signed scalar function ``g(t, x, u)``; an edge with
direction ``d`` (+1 or -1) and hysteresis band ``b >= 0`` is *enabled* when
``phi = d*g - b > 0``. Two edges on the same ``g`` with opposite directions
and a band ``b`` form a hysteresis of width ``2b``. An edge without guard is
enabled as soon as its dwell time has passed (a timed transition).

Firing. An edge can fire only when it is enabled, armed and the automaton
has stayed ``dwell`` seconds in the source mode. The edge just taken is
disarmed until its guard is seen not enabled again (so a reset that leaves
the state inside the guard does not re-trigger it); every other edge of the
new mode is armed on entry. When several edges can fire at one instant, the
highest ``priority`` wins, then the one declared first.

``semantics='sampled'`` (for discrete controllers): guards are evaluated at
the communication points only, in ``output(t)``, before the outputs are
computed, so the output at ``t`` already belongs to the new mode. The flow
(or discrete ``update``) then runs over the step without looking at guards.

``semantics='located'`` (for continuous flows): inside ``do_step`` the flow is
integrated by RK4 sub-steps; when an armed edge's ``phi`` goes from <= 0 to > 0
over a sub-step, the crossing is located by root finding on ``tau -> phi(RK4
step of size tau)``, the step is redone from the sub-step start to the event
(the state put on its right side, the end of the final bracket where
``phi > 0``, so the guard taken holds and the reverse one does not), the reset
applied, and the rest of the step integrated in the new mode. Dwell expiries
split sub-steps so a timed edge fires at its exact time. A NaN guard value is a
:class:`SimulationError` naming automaton, edge and time.

First evaluation. The guards are first evaluated with the inputs of ``t0``:
in ``output(t0)`` for a feedthrough automaton, else at the start of the first
step (so the output at ``t0`` of an automaton without feedthrough belongs to
the initial mode).

Guards on inputs. An automaton whose guards read its inputs has direct
feedthrough (its output at ``t`` depends, through the mode, on ``u(t)``):
declare ``feedthrough=True``. Without it the automaton would run before its
sources in the evaluation order and see their previous outputs, so the result
would change silently: construction is an error instead (a
:class:`ParameterError` naming the edge and the ports), found by evaluating
every guard once at ``x0`` on a dict that records which inputs are read (a
guard that reads an input only in some branch may escape this check). A
located automaton whose guards read signals of other blocks (e.g. a plant
FMU) sees them held over its step; it settles at the communication points, and
a :class:`~automaton.master.Master` with ``event_location=True`` locates those
crossings inside the macro step by rolling back every block and redoing the
step to the event (see there).

Cascades. After every jump the new mode's edges are checked at the same
instant (a jump may enable another). More than ``max_jumps`` jumps within
``zeno_window`` seconds raise :class:`ZenoError`, naming time, mode and the
edges taken, instead of hanging.

Invariants. A mode's ``invariant(t, x, u) >= 0`` must hold whenever the
automaton rests in it; a violation with no edge to take is a
:class:`SimulationError`.

The rules of enabling, arming, dwell, choice, the jumps' bookkeeping and the Zeno
count are :class:`~automaton.firing.Firing`'s, for one instance: the same code as a
:class:`~automaton.family.HybridFamily`'s round.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence, cast

import numpy as np

from .block import Block
from .events import bracket_root
from .exceptions import ParameterError, ShapeError, SimulationError, ZenoError, did_you_mean
from .firing import Firing
from .integrate import rk4_step
from .trace import Jump
from .validate import as_array, nonnegative_float, positive_int

__all__ = ["Mode", "Edge", "HybridAutomaton"]

Fn = Callable[..., Any]


@dataclass(frozen=True)
class Mode:
    """A discrete state q of the automaton.

    Parameters
    ----------
    name : str
    flow : callable ``(t, x, u) -> dx/dt``, optional
        Continuous dynamics in this mode.
    update : callable ``(t, x, u, h) -> x_next``, optional
        Discrete dynamics, applied once per step of the automaton.
    output : callable ``(t, x, u) -> dict or array``, optional
        Output map; a dict port -> value, or an array for a single output
        port. Default: the state on a port named ``x``.
    invariant : callable ``(t, x, u) -> float``, optional
        ``>= 0`` while the automaton may stay in this mode.
    active : sequence of str
        Names of the automaton's inner blocks that run in this mode.
    """

    name: str
    flow: Fn | None = None
    update: Fn | None = None
    output: Fn | None = None
    invariant: Fn | None = None
    active: tuple[str, ...] = ()


@dataclass(frozen=True)
class Edge:
    """A transition ``source -> target``.

    Parameters
    ----------
    source, target : str
        Mode names.
    guard : callable ``(t, x, u) -> float``, optional
        Signed guard; ``None`` makes a timed edge (fires after ``dwell``).
    direction : {+1, -1}
        Enabled when ``direction * guard > hysteresis``.
    reset : callable ``(t, x, u) -> x``, optional
        Reset map applied on the jump (default identity).
    priority : int
        Higher wins among edges that can fire at one instant.
    hysteresis : float or array (N,)
        Band ``b >= 0`` the guard must pass; in a
        :class:`~automaton.family.HybridFamily` of N instances one band per instance
        may be given (tuning groups of one switch in one fleet).
    dwell : float or array (N,)
        Minimum time in ``source`` before the edge may fire (per instance as
        ``hysteresis``).
    name : str, optional
        Default ``"source->target"``.
    """

    source: str
    target: str
    guard: Fn | None = None
    direction: int = 1
    reset: Fn | None = None
    priority: int = 0
    hysteresis: float = 0.0
    dwell: float = 0.0
    name: str = ""

    @property
    def label(self) -> str:
        return self.name or f"{self.source}->{self.target}"


class _ReadRecorder(dict):
    """A copy of an input dict that records which ports are read."""

    def __init__(self, u: Mapping[str, np.ndarray]):
        super().__init__({p: v.copy() for p, v in u.items()})
        self.read: set[str] = set()

    def __getitem__(self, port):
        self.read.add(port)
        return super().__getitem__(port)

    def get(self, port, default=None):
        self.read.add(port)
        return super().get(port, default)


def check_edges(edges: Sequence[Edge], names: Sequence[str], instances: int | None = None
                ) -> None:
    """Raise a ParameterError for an edge with an unknown mode, a direction other than
    +1 or -1, a negative hysteresis or dwell, or a second unguarded edge out of a mode
    (shared by :class:`HybridAutomaton` and :class:`~automaton.family.HybridFamily`); a
    family's ``instances`` N allow a hysteresis or dwell per instance, (N,)."""
    unguarded: dict[str, str] = {}
    for e in edges:
        if not isinstance(e, Edge):
            raise ParameterError(f"`edges` must hold Edge objects; got {type(e).__name__}.")
        for end in ("source", "target"):
            q = getattr(e, end)
            if q not in names:
                raise ParameterError(f"edge {e.label!r}: unknown {end} mode {q!r}"
                                     f"{did_you_mean(q, names)}; modes: {list(names)}.")
        if e.direction not in (1, -1):
            raise ParameterError(f"edge {e.label!r}: `direction` must be +1 or -1; "
                                 f"got {e.direction!r}.")
        for what in ("hysteresis", "dwell"):
            v = getattr(e, what)
            if np.ndim(v) == 0:
                nonnegative_float(f"edge {e.label!r}: {what}", v)
                continue
            a = np.asarray(v, dtype=float)
            if instances is None or a.shape != (instances,):
                want = "a number" if instances is None else f"a number or shape ({instances},)"
                raise ParameterError(f"edge {e.label!r}: `{what}` must be {want}; got shape "
                                     f"{a.shape}.")
            if not (np.isfinite(a) & (a >= 0)).all():
                raise ParameterError(f"edge {e.label!r}: `{what}` must be finite and >= 0 "
                                     f"per instance; got {a.tolist()}.")
        if e.guard is None:
            if e.source in unguarded:
                raise ParameterError(f"mode {e.source!r} has two unguarded edges "
                                     f"({unguarded[e.source]!r} and {e.label!r}); the "
                                     f"automaton would be non-deterministic.")
            unguarded[e.source] = e.label


class HybridAutomaton(Block):
    """A hybrid I/O automaton that sits in a :class:`~automaton.diagram.Diagram`.

    Parameters
    ----------
    name : str
    modes : sequence of Mode
    edges : sequence of Edge
    init_mode : str
    x0 : array_like, shape (n,)
        Initial continuous state (may be empty for a purely discrete automaton).
    inputs, outputs : mapping of str to int
    semantics : {'sampled', 'located'}
    substeps : int
        RK4 sub-steps per step for continuous flows.
    feedthrough : bool
        Whether the output maps read the inputs.
    period : float, optional
        Sample period (see :class:`Block`).
    blocks : mapping of str to Block, optional
        Inner blocks; a mode's ``active`` names the ones that run in it. An
        inner block's inputs are fed from the automaton's inputs of the same
        name; its outputs are read by the mode's output map through
        ``automaton.blocks[name].y``.
    ticks : mapping of str to sequence of str (or None), optional
        Clock outputs (:attr:`~automaton.block.Block.clock_outputs`): each port ticks
        at every jump along the named edges (None: along every edge), carrying the
        number of its ticks so far; wired to an input clock (an FMU's triggered input
        Clock), it activates the clock at the jump times. A jump the master locates
        ticks at its time; a jump inside the automaton's own step is seen at the next
        communication point.
    max_jumps : int
        Cap on cascaded jumps within ``zeno_window`` seconds.
    zeno_window : float
    locate_tol : float
        Width of the final bracket of a located event, seconds.
    """

    def __init__(self, name: str, modes: Sequence[Mode], edges: Sequence[Edge], init_mode: str,
                 x0=(), *, inputs: Mapping[str, int] | None = None,
                 outputs: Mapping[str, int] | None = None, semantics: str = "sampled",
                 substeps: int = 1, feedthrough: bool = False, period: float | None = None,
                 blocks: Mapping[str, Block] | None = None, max_jumps: int = 50,
                 zeno_window: float = 1e-9, locate_tol: float = 1e-13,
                 ticks: Mapping[str, Sequence[str] | None] | None = None):
        x0 = as_array("x0", x0, (None,))
        if outputs is None:
            outputs = {"x": x0.size} if x0.size else {}
        ticks = dict(ticks or {})
        for port in ticks:
            if port in outputs:
                raise ParameterError(f"`ticks`: the clock output {port!r} is also an output "
                                     f"port; give it another name.")
        super().__init__(name, inputs, {**outputs, **dict.fromkeys(ticks, 1)},
                         feedthrough=feedthrough, period=period)
        self.clock_outputs = frozenset(ticks)
        labels = [e.label for e in edges if isinstance(e, Edge)]
        for port, on in ticks.items():
            for lbl in on or ():
                if lbl not in labels:
                    raise ParameterError(f"`ticks`: port {port!r} names the edge {lbl!r}, "
                                         f"which the automaton does not have"
                                         f"{did_you_mean(str(lbl), labels)}; edges: {labels}.")
        #: clock output port -> the edge labels it ticks on (None: every edge)
        self._ticks = {p: None if on is None else frozenset(on) for p, on in ticks.items()}
        if semantics not in ("sampled", "located"):
            raise ParameterError(f"`semantics` must be 'sampled' or 'located'; got {semantics!r}.")
        self.semantics = semantics
        self.substeps = positive_int("substeps", substeps)
        self.max_jumps = positive_int("max_jumps", max_jumps)
        self.zeno_window = nonnegative_float("zeno_window", zeno_window)
        self.locate_tol = nonnegative_float("locate_tol", locate_tol)
        self.blocks: dict[str, Block] = dict(blocks or {})
        self._modes: list[Mode] = list(modes)
        self._edges: list[Edge] = list(edges)
        self._validate(init_mode, x0)
        self.mode_names = [m.name for m in self._modes]
        self._mode_ix = {m.name: i for i, m in enumerate(self._modes)}
        # The discrete state and the firing rules: a family's, for one instance.
        self._fire = Firing(self._edges, self.mode_names, [self._mode_ix[init_mode]],
                            max_jumps=self.max_jumps, zeno_window=self.zeno_window)
        self._out = self._fire.out  # per mode, its edges in firing order
        # The guard values of the edges visited last (a jump's edge was visited in its round).
        self._g: dict[int, float] = {}
        self._t = 0.0  # the instant being settled
        self.init_mode, self.x0 = init_mode, x0
        self.master_locates = False  #: set by a Master with event_location=True
        self.reset_state()
        if not self.feedthrough and self.inputs:
            self._check_guard_inputs()

    # -- validation ---------------------------------------------------------------------------
    def _validate(self, init_mode: str, x0: np.ndarray) -> None:
        if not self._modes:
            raise ParameterError("`modes` must hold at least one Mode; got none.")
        names = [m.name for m in self._modes]
        for m in self._modes:
            if not isinstance(m, Mode):
                raise ParameterError(f"`modes` must hold Mode objects; got {type(m).__name__}.")
            if names.count(m.name) > 1:
                raise ParameterError(f"`modes`: the mode name {m.name!r} is used twice.")
            if m.flow is not None and m.update is not None:
                raise ParameterError(f"mode {m.name!r}: give `flow` or `update`, not both.")
            if self.semantics == "located" and m.update is not None:
                raise ParameterError(f"mode {m.name!r}: semantics='located' needs continuous "
                                     f"flows; got a discrete `update`.")
            for b in m.active:
                if b not in self.blocks:
                    raise ParameterError(f"mode {m.name!r}: unknown inner block {b!r} in `active`"
                                         f"{did_you_mean(b, self.blocks)}.")
            values = set(self.outputs) - self.clock_outputs
            if m.output is None and values and values != {"x"}:
                raise ParameterError(f"mode {m.name!r} needs an `output` map for the outputs "
                                     f"{sorted(values)}.")
        if init_mode not in names:
            raise ParameterError(f"`init_mode`: unknown mode {init_mode!r}"
                                 f"{did_you_mean(init_mode, names)}; modes: {names}.")
        check_edges(self._edges, names)
        if "x" in self.outputs and self.outputs["x"] != x0.size:
            raise ShapeError(f"output port 'x' has size {self.outputs['x']} but `x0` has shape "
                             f"{x0.shape}.")

    def _check_guard_inputs(self) -> None:
        """Raise when a guard reads an input of an automaton without feedthrough (once, at
        construction, so the hot path pays nothing)."""
        for e in self._edges:
            if e.guard is None:
                continue
            view = _ReadRecorder(self.u)
            try:
                e.guard(0.0, self.x0.copy(), view)
            except Exception:  # noqa: BLE001, S110 - a probe at x0; real evaluations raise
                pass
            if view.read:
                raise ParameterError(
                    f"automaton {self.name!r}: the guard of edge {e.label!r} reads the input(s) "
                    f"{sorted(view.read)}, so the output depends on u(t); pass "
                    f"feedthrough=True to HybridAutomaton.")

    # -- state --------------------------------------------------------------------------------
    def reset_state(self) -> None:
        """Return to Init: initial mode and state, no jumps."""
        self.x = self.x0.copy()
        self._fire.reset()
        self.jumps: list[Jump] = []
        self._unsettled = False
        self._tick_seen, self._tick_counts = 0, dict.fromkeys(self._ticks, 0)

    @property
    def mode(self) -> str:
        """Name of the current mode."""
        return self._modes[self.mode_index].name

    @property
    def mode_index(self) -> int:
        """Index of the current mode in :attr:`mode_names`."""
        return self._fire.mode_index.item(0)

    @property
    def jump_count(self) -> int:
        """Jumps taken since the start."""
        return self._fire.jump_count.item(0)

    @property
    def t_entry(self) -> float:
        """Time the current mode was entered."""
        return self._fire.t_entry.item(0)

    def initialize(self, t0: float) -> None:
        self.reset_state()
        self._fire.t_entry[0] = t0
        for b in self.blocks.values():
            b.initialize(t0)
        # The guards are first evaluated once the inputs of t0 are set: in output(t0) for
        # a feedthrough automaton (the master sets its inputs first), else at the start
        # of the first step (inputs are wired before do_step); here they are not set yet.
        self._unsettled = True

    def get_state(self):
        inner = {n: b.get_state() for n, b in self.blocks.items() if b.supports_rollback}
        return self.x.copy(), self._fire.get_state(), len(self.jumps), inner, self._unsettled

    def set_state(self, state) -> None:
        x, fire, nj, inner, self._unsettled = state
        self.x = x.copy()
        self._fire.set_state(fire)
        del self.jumps[nj:]
        if nj < self._tick_seen:  # the clock outputs count again from the kept jumps
            self._tick_seen, self._tick_counts = 0, dict.fromkeys(self._ticks, 0)
        for n, s in inner.items():
            self.blocks[n].set_state(s)

    # -- guards and jumps ---------------------------------------------------------------------
    def _phi(self, i: int, t: float, x: np.ndarray) -> float:
        g = float(cast(Fn, self._edges[i].guard)(t, x, self.u))
        if np.isnan(g):  # NaN: neither side of the threshold, so neither a crossing nor a rest
            self._nan(i, t)
        return self._fire.phi(i, g)

    def _nan(self, i: int, t: float, idx=None) -> None:
        raise SimulationError(f"automaton {self.name!r}: the guard of edge "
                              f"{self._edges[i].label!r} is NaN at t = {t:.9g} s in mode "
                              f"{self.mode!r}; a guard must be a number (check its inputs).",
                              t=t, block=self.name)

    def _can_fire(self, i: int, t: float) -> bool:
        return bool(self._fire.ready(i, t, 0))

    def _value(self, i: int) -> tuple[float, bool]:
        # A float: the engine's one-instance round works on Python scalars.
        g = float(cast(Fn, self._edges[i].guard)(self._t, self.x, self.u))
        self._g[i] = g
        return g, g != g

    def _settle(self, t: float) -> None:
        """Take every enabled edge at instant ``t`` (cascades), then check the invariant."""
        self._t = t
        self._fire.settle(t, self._value, self._nan, self._taken_now, self._zeno)
        inv = self._modes[self._fire.mode_index[0]].invariant
        if inv is not None and float(inv(t, self.x, self.u)) < 0.0:
            raise SimulationError(f"automaton {self.name!r}: the invariant of mode {self.mode!r} "
                                  f"is violated at t = {t:.9g} s and no edge can be taken.",
                                  t=t, block=self.name)

    def _taken_now(self, i: int, idx: np.ndarray) -> None:
        self._taken(i, self._t, self._g.get(i))  # the round's guard value (None: timed)

    def _jump(self, i: int, t: float) -> None:
        """Take edge ``i`` at ``t`` outside a round (a located event)."""
        self._fire.jump(i, 0, t)
        self._taken(i, t, float(cast(Fn, self._edges[i].guard)(t, self.x, self.u)))
        if self._fire.count(0, t).size:
            raise self._zeno(t)

    def _taken(self, i: int, t: float, g: float | None) -> None:
        """Edge ``i`` has been taken (mode, entry time, counter, arming) where its guard was
        ``g`` (None: a timed edge): reset and record (:meth:`Firing.record`)."""
        e = self._edges[i]
        past = self._fire.record(i, g)  # of the state before the reset
        if e.reset is not None:
            x = np.asarray(e.reset(t, self.x, self.u), dtype=float)
            if x.shape != self.x.shape:
                raise ShapeError(f"edge {e.label!r}: reset returned shape {x.shape}; expected "
                                 f"{self.x.shape}.")
            self.x = x
        self.jumps.append(Jump(self.name, float(t), self.jump_count, e.label, e.source, e.target,
                               past))

    def _zeno(self, t: float, idx=None) -> ZenoError:
        last = self.jumps[-min(4, self._fire.cluster_size(0)):]
        return ZenoError(f"automaton {self.name!r}: more than {self.max_jumps} jumps within "
                         f"{self.zeno_window:g} s at t = {t:.9g} s in mode {last[-1].source!r} "
                         f"(Zeno); last edges: {', '.join(j.edge for j in last)}. Add a "
                         f"hysteresis band or a dwell time.", t=t, block=self.name)

    # -- block protocol -----------------------------------------------------------------------
    def output(self, t: float) -> None:
        if self._unsettled:
            if self.feedthrough:
                self._unsettled = False
                self._settle(t)
        elif not self.master_locates:
            # Sampled automata jump here; located ones also settle here so guards on inputs
            # are seen at least at communication points (the master's event location, when
            # on, locates them inside the step instead).
            self._settle(t)
        mode = self._modes[self.mode_index]
        for bn in mode.active:
            b = self.blocks[bn]
            for p in b.inputs:
                b.u[p] = self.u[p]
            b.output(t)
        if self._ticks:
            self._tick_outputs()
        if mode.output is None:
            if "x" in self.y:
                self.y["x"] = self.x.copy()
            return
        out = mode.output(t, self.x, self.u)
        if isinstance(out, dict):
            self.y.update(out)
        else:
            (port,) = (p for p in self.y if p not in self._ticks)
            self.y[port] = out

    def _tick_outputs(self) -> None:
        """The clock outputs: the jumps along their edges so far (counted from the jumps
        recorded since the last call; from scratch after a rollback)."""
        n, counts = len(self.jumps), self._tick_counts
        if n < self._tick_seen:
            self._tick_seen, counts = 0, dict.fromkeys(self._ticks, 0)
        for j in self.jumps[self._tick_seen:n]:
            for port, on in self._ticks.items():
                if on is None or j.edge in on:
                    counts[port] += 1
        self._tick_seen, self._tick_counts = n, counts
        for port, c in counts.items():
            self.y[port] = np.array([float(c)])

    def do_step(self, t: float, h: float) -> None:
        if self._unsettled:
            self._unsettled = False
            self._settle(t)
        mode = self._modes[self.mode_index]
        for bn in mode.active:
            self.blocks[bn].do_step(t, h)
        if mode.update is not None:
            self.x = np.asarray(mode.update(t, self.x, self.u, h), dtype=float)
        elif mode.flow is not None:
            if self.semantics == "located":
                self._flow_located(t, h)
            else:
                hs = h / self.substeps
                for i in range(self.substeps):
                    self.x = rk4_step(cast(Fn, mode.flow), t + i * hs, self.x, hs, self.u)

    def _flow_located(self, t: float, h: float) -> None:
        t_end = t + h
        hs = h / self.substeps
        grid = [t + i * hs for i in range(1, self.substeps)] + [t_end]
        tc, gi = t, 0
        while gi < len(grid):
            mode = self._modes[self.mode_index]
            out = self._out[self.mode_index]
            t_next = grid[gi]
            # Split at the next dwell expiry so timed and dwell-gated edges fire on time.
            t_entry, armed = self.t_entry, self._fire.armed
            for i in out:
                te = t_entry + self._edges[i].dwell
                if tc < te < t_next and armed[i, 0]:
                    t_next = te
            x_new = rk4_step(cast(Fn, mode.flow), tc, self.x, t_next - tc, self.u)
            best = None  # (tau, rank, edge index) of the earliest crossing
            for rank, i in enumerate(out):
                e = self._edges[i]
                if e.guard is None or not self._can_fire(i, t_next):
                    continue
                p0 = self._phi(i, tc, self.x)
                if p0 > 0.0:
                    continue  # enabled but disarmed (just taken): not a crossing
                p1 = self._phi(i, t_next, x_new)
                if p1 <= 0.0:
                    continue
                tau = self._locate(cast(Fn, mode.flow), i, tc, self.x, 0.0, t_next - tc, p0, p1)
                if best is None or (tau, rank) < best[:2]:
                    best = (tau, rank, i)
            if best is None:
                self.x, tc = x_new, t_next
                if t_next == grid[gi]:
                    gi += 1
                self._settle(tc)  # arms, timed edges, dwell expiry, invariant
                continue
            tau, _, i = best
            te = tc + tau
            self.x = rk4_step(cast(Fn, mode.flow), tc, self.x, tau, self.u)
            self._jump(i, te)
            self._settle(te)
            tc = te

    def _locate(self, flow: Fn, i: int, t0: float, x0: np.ndarray, a: float, b: float,
                fa: float, fb: float) -> float:
        """The far end (``phi > 0``) of the located crossing of ``phi(RK4 step of tau)``.

        The edge is taken on the event's right side, where its guard holds: a reset
        that keeps the state there cannot leave it inside the reverse edge's guard."""
        u = self.u
        _, hi = bracket_root(lambda c: self._phi(i, t0 + c, rk4_step(flow, t0, x0, c, u)),
                             a, b, fa, fb, self.locate_tol * max(1.0, abs(t0)))
        return hi

    # -- hooks for the master's event location (guards on other blocks' signals) -------------
    def armed_phis(self, t: float) -> list[tuple[int, float]]:
        """``(edge index, phi)`` of the guarded edges of the current mode that can fire."""
        return [(i, self._phi(i, t, self.x)) for i in self._out[self.mode_index]
                if self._edges[i].guard is not None and self._can_fire(i, t)]

    def phi(self, i: int, t: float) -> float:
        """``direction * guard - hysteresis`` of edge ``i`` now."""
        return self._phi(i, t, self.x)

    def fire(self, i: int, t: float) -> None:
        """Take edge ``i`` at ``t`` (located by the master), then settle cascades."""
        self._jump(i, t)
        self._settle(t)
