"""A family of N instances of one hybrid automaton, stepped as one block.

Where a diagram holds many identical agents, one block with ``(N, k)`` ports
replaces N blocks with ``(k,)`` ports, and the automaton that switches each
agent's controller becomes a *family*: one discrete mode per instance, guards
evaluated for all instances in one call, resets, arming and dwell timers per
instance, every jump recorded with its instance index
(:attr:`automaton.trace.Jump.instance`). A family of one instance is the
readable single-plant case of the same code.

Semantics of a family
---------------------
The sampled semantics of :class:`~automaton.hybrid.HybridAutomaton`, per
instance: at each communication point ``t``, in ``output(t)`` and before the
outputs are computed, every edge whose source is an instance's mode is
checked. An edge with direction ``d`` and hysteresis ``b`` is enabled for
instance ``i`` when ``phi_i = d*g_i - b > 0``; it fires when enabled, armed
and the instance has stayed ``dwell`` seconds in its mode. The edge just
taken is disarmed for that instance until its guard is seen not enabled.
Among the edges that can fire for one instance the highest ``priority``
wins, then the one declared first. After a round of jumps the new modes'
edges are checked again at the same instant (cascades); an instance that
jumps more than ``max_jumps`` times at one instant raises :class:`ZenoError`
naming the instances. A guard value that is NaN is an error, not a crossing.
These rules are :class:`~automaton.firing.Firing`'s, shared with the single
automaton.

Guards are vectorised: ``guard(t, x, u) -> (N,)`` with ``x`` the family's
continuous state ``(N, n)`` (may have n = 0) and ``u`` its input dict. In
each round every guard of an edge leaving an occupied mode is evaluated once,
at the start of the round: the jumps of one round are simultaneous (their
resets do not change what the other edges of the round see). A guard of the
form ``max_j |u[port][:, j]| - offset`` is best given as an
:class:`InfNormGuard`, which the compiled round evaluates itself. A
reset is ``reset(t, x, u, idx) -> (len(idx), n)`` (or ``None`` to keep ``x``)
for the instances ``idx`` that take the edge. Continuous flows and located
events are :class:`~automaton.hybrid.HybridAutomaton`'s; a family is for
discrete (sampled) controllers and supervisors.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Mapping, Sequence, cast

import numpy as np

from .block import Block, PortSpec, port_shape
from .exceptions import ParameterError, ShapeError, SimulationError, ZenoError, did_you_mean
from .firing import Firing
from .hybrid import Edge, check_edges
from .native import Buffers, Library, Signature, choose, register
from .trace import Jump
from .validate import positive_int

__all__ = ["HybridFamily", "InfNormGuard"]


class InfNormGuard:
    """The guard ``g_i = max_{lo <= j < hi} |u[port][i, j]| - offset``: an infinity norm
    over columns ``lo..hi-1`` of an input, less a threshold (the form of the paper's
    S = ||e_Theta||_inf - eps). A family's compiled round evaluates it itself; called,
    ``guard(t, x, u)`` is the numpy reference. ``offset`` is one number, or one per
    instance (an array (N,): tuning groups of one switch in one fleet).
    """

    def __init__(self, port: str, columns: tuple[int, int], offset):
        lo, hi = (int(c) for c in columns)
        if not 0 <= lo < hi:
            raise ParameterError(f"`columns` must be (lo, hi) with 0 <= lo < hi; got "
                                 f"{columns!r}.")
        self.port, self.lo, self.hi = str(port), lo, hi
        off = np.asarray(offset, dtype=float)
        if off.ndim > 1 or not np.isfinite(off).all():
            raise ParameterError(f"`offset` must be a finite number or one per instance "
                                 f"(N,); got {offset!r}.")
        self.offset: float | np.ndarray = float(off) if off.ndim == 0 else off.copy()

    def __call__(self, t: float, x: np.ndarray, u: Mapping[str, np.ndarray]) -> np.ndarray:
        return np.abs(u[self.port][:, self.lo:self.hi]).max(axis=1) - self.offset


class HybridFamily(Block):
    """N instances of a sampled hybrid automaton with per-instance modes.

    Parameters
    ----------
    name : str
    instances : int
        N, the number of instances.
    modes : sequence of str
        The mode names Q (shared by all instances).
    edges : sequence of Edge
        Transitions with vectorised guards ``(t, x, u) -> (N,)`` and resets
        ``(t, x, u, idx) -> rows``; ``None`` guard makes a timed edge.
    init_mode : str or sequence of str
        The initial mode of every instance, or one per instance.
    x0 : array_like, shape (N, n), optional
        Initial continuous state (default none, n = 0).
    inputs, outputs : mapping of str to int or shape
    feedthrough : bool
        Whether outputs (and hence guards, evaluated in ``output``) read the
        inputs at ``t``.
    period : float, optional
    max_jumps : int
        Cap on cascaded jump rounds at one instant.
    kernel : {'auto', 'c', 'numpy'}
        Each round's arithmetic (arming, firing, dwell, the jumps' bookkeeping and
        :class:`InfNormGuard` values) compiled (:mod:`automaton.native`) or in numpy;
        other guards, resets and records are Python either way.
    """

    def __init__(self, name: str, instances: int, modes: Sequence[str], edges: Sequence[Edge],
                 init_mode: str | Sequence[str], x0=None, *,
                 inputs: Mapping[str, PortSpec] | None = None,
                 outputs: Mapping[str, PortSpec] | None = None, feedthrough: bool = False,
                 period: float | None = None, max_jumps: int = 50, kernel: str = "auto"):
        super().__init__(name, inputs, outputs, feedthrough=feedthrough, period=period)
        self.n_instances = N = positive_int("instances", instances)
        self.max_jumps = positive_int("max_jumps", max_jumps)
        self.mode_names = [str(m) for m in modes]
        if not self.mode_names:
            raise ParameterError("`modes` must name at least one mode; got none.")
        if len(set(self.mode_names)) != len(self.mode_names):
            raise ParameterError(f"`modes` must be distinct; got {self.mode_names}.")
        self._mode_ix = {m: i for i, m in enumerate(self.mode_names)}
        self._edges = list(edges)
        check_edges(self._edges, self.mode_names, N)
        names = [init_mode] * N if isinstance(init_mode, str) else list(init_mode)
        if len(names) != N:
            raise ShapeError(f"`init_mode` must be one mode or {N} modes; got {len(names)}.")
        for m in names:
            if m not in self._mode_ix:
                raise ParameterError(f"`init_mode`: unknown mode {m!r}"
                                     f"{did_you_mean(m, self.mode_names)}; modes: "
                                     f"{self.mode_names}.")
        # The discrete state and the rules that move it; its arrays are updated in place,
        # never replaced (the compiled round reads them by address), and shown here.
        f = self._fire = Firing(self._edges, self.mode_names,
                                [self._mode_ix[m] for m in names], max_jumps=self.max_jumps)
        self._order, self._src, self._dst = f.order, f.src, f.dst
        self.mode_index, self.t_entry, self.jump_count = f.mode_index, f.t_entry, f.jump_count
        self._armed = f.armed  # (E, N): rows contiguous
        self.x0 = np.zeros((N, 0)) if x0 is None else np.array(x0, dtype=float)
        if self.x0.ndim != 2 or self.x0.shape[0] != N:
            raise ShapeError(f"`x0` must have shape ({N}, n); got {self.x0.shape}.")
        # One row of guard values per distinct guard (edges may share one), and whether
        # every guard has an edge out of every mode (then each round evaluates them all).
        self._guard_edges = list({id(e.guard): e for e in self._edges
                                  if e.guard is not None}.values())
        self._every_mode_guarded = all(
            {e.source for e in self._edges if e.guard is g.guard} == set(self.mode_names)
            for g in self._guard_edges)
        self._lib = choose(kernel, FAMILY.load, "family")
        if self._lib is not None:
            guards = [e.guard for e in self._guard_edges]
            gidx = [next((r for r, g in enumerate(guards) if e.guard is g), -1)
                    for e in self._edges]
            self._cb = b = Buffers(G=(max(len(guards), 1), N), fired=np.zeros(N, np.int64),
                                   nfire=np.zeros(len(self._edges), np.int64))
            # Rows of G the kernel computes itself from a copy of the input it reads.
            norms = [(r, g) for r, g in enumerate(guards) if isinstance(g, InfNormGuard)
                     and g.port in self.inputs
                     and g.hi <= port_shape(self.inputs[g.port])[-1]
                     and np.size(g.offset) in (1, N)]
            self._norm_ids = {id(g) for _, g in norms}
            widths = {g.port: port_shape(self.inputs[g.port])[-1] for _, g in norms}
            starts = dict(zip(widths, np.cumsum([0, *[N * k for k in widths.values()]])[:-1],
                              strict=True))
            xn = np.zeros(max(sum(N * k for k in widths.values()), 1))  # the ports, in one
            self._norm_in = {p: xn[starts[p]:starts[p] + N * k].reshape(N, k)
                             for p, k in widths.items()}
            self._norm_rows = [(r, self._guard_edges[r]) for r, _ in norms]
            i64 = [np.array(v, dtype=np.int64) for v in ([r for r, _ in norms],
                   [starts[g.port] for _, g in norms], [widths[g.port] for _, g in norms],
                   [g.lo for _, g in norms], [g.hi for _, g in norms])]
            self._round = FAMILY_ROUND.bind(
                self._lib, N=N, E=len(self._edges), order=np.array(self._order, dtype=np.int64),
                src=self._src, dst=self._dst,
                dir=np.array([float(e.direction) for e in self._edges]),
                hyst=f.hysteresis, dwell=f.dwell,
                gidx=np.array(gidx, dtype=np.int64), G=b.G, mode=self.mode_index,
                armed=self._armed.view(np.uint8), t_entry=self.t_entry,
                jump_count=self.jump_count, fired=b.fired, nfire=b.nfire, t=0.0, NR=len(norms),
                row=i64[0], Xn=xn, off=i64[1], k=i64[2], lo=i64[3], hi=i64[4],
                offset=np.array([np.broadcast_to(g.offset, (N,)) for _, g in norms]
                                ).reshape(len(norms), N))
        # The instant being settled and its round's guard values (for the jump records).
        self._t, self._cache = 0.0, cast(dict[int, tuple[np.ndarray, bool]], {})
        # whether a compiled round still needs guards evaluated in Python
        self._py_guards = self._lib is not None and len(self._norm_ids) < len(self._guard_edges)
        self.reset_state()

    # -- state --------------------------------------------------------------------------------
    def reset_state(self) -> None:
        """Return every instance to Init: initial mode and state, no jumps."""
        self.x = self.x0.copy()
        self._fire.reset()
        self.jumps: list[Jump] = []

    def initialize(self, t0: float) -> None:
        # Guards are first evaluated in output(t0), when the inputs of t0 are wired.
        self.reset_state()
        self.t_entry[:] = t0

    def get_state(self):
        return self.x.copy(), self._fire.get_state(), len(self.jumps)

    def set_state(self, state) -> None:
        x, fire, nj = state
        self.x = x.copy()
        self._fire.set_state(fire)
        del self.jumps[nj:]

    def members(self, mode: str) -> np.ndarray:
        """Indices of the instances now in ``mode``."""
        return np.flatnonzero(self.mode_index == self._mode_ix[mode])

    # -- guards and jumps ---------------------------------------------------------------------
    def _guard_values(self, e: Edge, t: float, cache: dict, nan: bool = True
                      ) -> tuple[np.ndarray, bool]:
        """The guard's values (N,) at ``t`` and (with ``nan``) whether any is NaN, once
        per guard (the compiled round finds NaN itself)."""
        hit = cache.get(id(e.guard))
        if hit is None:
            guard = cast(Callable, e.guard)  # settle() asks only for guarded edges
            g = guard(t, self.x, self._guard_inputs())
            if g.__class__ is not np.ndarray or g.dtype != np.float64 or g.ndim != 1:
                g = np.asarray(g, dtype=float).reshape(-1)
            if g.shape != (self.n_instances,):
                raise ShapeError(f"family {self.name!r}: guard of edge {e.label!r} returned "
                                 f"shape {g.shape}; expected ({self.n_instances},).")
            hit = cache[id(e.guard)] = (g, nan and bool(np.isnan(g).any()))
        return hit

    def _guard_inputs(self):
        """What the guards get as ``u`` (the input dict; subclasses may reshape it)."""
        return self.u

    def _round_guards(self, t: float, nan: bool = True, skip: frozenset | set = frozenset()
                      ) -> dict[int, tuple[np.ndarray, bool]]:
        """The guards of a round, evaluated once each at its start (before its jumps and
        resets, so edges see one state whatever their order) and only those of edges
        whose source mode has an instance; the guards in ``skip`` (by id) are not."""
        cache: dict[int, tuple[np.ndarray, bool]] = {}
        if self._every_mode_guarded:  # each guard leaves every mode: no occupancy to test
            for e in self._guard_edges:
                if id(e.guard) not in skip:
                    self._guard_values(e, t, cache, nan)
            return cache
        occupied = np.bincount(self.mode_index, minlength=len(self.mode_names)) > 0
        for e, src in zip(self._edges, self._src.tolist(), strict=True):
            if e.guard is not None and occupied[src] and id(e.guard) not in skip:
                self._guard_values(e, t, cache, nan)
        return cache

    def settle(self, t: float) -> None:
        """Take every edge that can fire at ``t``, for all instances (cascades capped)."""
        self._t = t
        if self._lib is not None:
            self._round.args.t = t
            return self._fire.settle(t, None, self._nan, self._taken_now, self._zeno,
                                     self._round_c)
        self._fire.settle(t, None, self._nan, self._taken_now, self._zeno, self._round_numpy)

    def _round_numpy(self, t: float) -> np.ndarray | None:
        cache = self._cache = self._round_guards(t)
        return self._fire.round(t, lambda i: self._guard_values(self._edges[i], t, cache),
                                self._nan)

    def _python_guards(self, t: float) -> None:
        """The guards the compiled round does not compute, evaluated into its rows of G
        (and the cache the jump records read), as :meth:`_round_c` evaluates them."""
        b = self._cb
        cache = self._cache = self._round_guards(t, nan=False, skip=self._norm_ids)
        for r, e in enumerate(self._guard_edges):
            hit = cache.get(id(e.guard))
            if hit is not None:  # else no instance is in a mode this guard leaves
                b.G[r] = hit[0]

    def _round_c(self, t: float) -> np.ndarray | None:
        """:meth:`Firing.round` in one compiled call (the guards evaluated here, once per
        round, the compiled ones by the kernel)."""
        b = self._cb
        if self._py_guards:
            cache = self._cache = self._round_guards(t, nan=False, skip=self._norm_ids)
            for r, e in enumerate(self._guard_edges):
                hit = cache.get(id(e.guard))
                if hit is not None:  # else no instance is in a mode this guard leaves
                    b.G[r] = hit[0]
        else:
            cache = self._cache = {}
        if self._norm_in:
            inputs = self._guard_inputs()
            for port, buf in self._norm_in.items():
                buf[...] = inputs[port]
        n = self._round()
        if n == 0:
            return None
        if n < 0:  # a NaN guard where its edge applies (nothing taken): numpy names it
            return self._round_numpy(t)
        for r, e in self._norm_rows:  # the kernel's guard values, for the jump records
            cache[id(e.guard)] = (b.G[r], False)
        return b.fired

    def _settle_after(self, n: int, t: float) -> None:
        """The rest of :meth:`settle` at ``t`` after a compiled round (its struct's time
        ``t``) called outside it returned ``n`` (a native step, :mod:`automaton.chain`):
        that round's jumps, then rounds until none fires, as :meth:`settle` takes them."""
        if n == 0:
            return
        if n < 0:  # a NaN guard: numpy's round names it
            fired = self._round_numpy(t)
        else:  # (the guards evaluated in Python before the round are in the cache)
            cache = self._cache if self._py_guards else {}
            self._cache = cache
            for r, e in self._norm_rows:
                cache[id(e.guard)] = (self._cb.G[r], False)
            fired = self._cb.fired
        f = self._fire
        while fired is not None:
            # by the instances that jumped (a few of the family's), not by masks of all:
            # the edges in firing order, each with its instances in ascending order, as
            # Firing.taken gives them
            k = np.flatnonzero(fired >= 0)
            edge = fired[k]
            for i in (f.order if len(k) > 1 else edge.tolist()):
                idx = k[edge == i] if len(k) > 1 else k
                if idx.size:
                    self._taken_now(i, idx)
            over = f.count_at(k, t)
            if over.size:
                raise self._zeno(t, over)
            fired = self._round_c(t)

    def _nan(self, i: int, t: float, bad: np.ndarray) -> None:
        raise SimulationError(f"family {self.name!r}: the guard of edge {self._edges[i].label!r} "
                              f"is NaN at t = {t:.9g} s for instance(s) {bad.tolist()}.", t=t,
                              block=self.name)

    def _zeno(self, t: float, many: np.ndarray) -> ZenoError:
        return ZenoError(f"family {self.name!r}: instance(s) {many.tolist()} jumped more than "
                         f"{self.max_jumps} times at t = {t:.9g} s (Zeno); add a hysteresis "
                         f"band or a dwell time.", t=t, block=self.name)

    def _taken_now(self, i: int, idx: np.ndarray) -> None:
        g = self._edges[i].guard
        self._taken(i, self._t, idx, None if g is None else self._cache[id(g)][0])

    def _taken(self, i: int, t: float, idx: np.ndarray, g: np.ndarray | None) -> None:
        """Instances ``idx`` have taken edge ``i`` (modes, entry times, counters and
        arming updated): apply its reset, record the jumps, run the entry hook."""
        e = self._edges[i]
        past = None if g is None else self._fire.record(i, g)  # before the reset
        if e.reset is not None:
            rows = e.reset(t, self.x, self.u, idx)
            if rows is not None:
                self.x[idx] = np.asarray(rows, dtype=float)
        # the records as lists (one conversion per array, not per instance)
        ks, tf = idx.tolist(), float(t)
        phis = [0.0] * len(ks) if past is None else np.asarray(past, dtype=float)[idx].tolist()
        self.jumps.extend([Jump(self.name, tf, j, e.label, e.source, e.target, phi, instance=k)
                           for k, j, phi in zip(ks, self.jump_count[idx].tolist(), phis,
                                                strict=True)])
        self._entered(idx, e.target, t)

    def _entered(self, idx: np.ndarray, mode: str, t: float) -> None:
        """Hook: instances ``idx`` have just entered ``mode`` (after the reset)."""

    # -- block protocol -----------------------------------------------------------------------
    def output(self, t: float) -> None:
        self.settle(t)
        self._output(t)

    def _output(self, t: float) -> None:
        """Compute ``self.y`` from the modes now in force (subclasses implement it)."""


#: The arguments of ``k_family_round`` (``family.c``): the number of instances that
#: fire, or -1 for a NaN guard where its edge applies (numpy then names it).
FAMILY_ROUND = Signature("k_family_round", """
    int N; int E; const int64_t *order; const int64_t *src; const int64_t *dst;
    const double *dir; const double *hyst; const double *dwell; const int64_t *gidx;
    double *G; int64_t *mode; uint8_t *armed; double *t_entry; int64_t *jump_count;
    int64_t *fired; int64_t *nfire; double t; int NR; const int64_t *row; const double *Xn;
    const int64_t *off; const int64_t *k; const int64_t *lo; const int64_t *hi;
    const double *offset""", lowest=-1)
#: The compiled round of :class:`HybridFamily`.
FAMILY = Library("family", [Path(__file__).resolve().parent / "family.c"], [FAMILY_ROUND])


def _family_selftest() -> None:
    """A compiled family gives numpy's modes and jumps (guards crossing fast and slowly,
    hysteresis, dwell, a timed edge)."""
    from .diagram import Diagram
    from .master import Master

    class Source(Block):  # guard signals crossing zero fast and slowly
        def output(self, t):
            self.y["g"] = np.sin(np.geomspace(40.0, 2.0, 5) * t + np.arange(5))[:, None]

    def guard(t, x, u):
        return u["g"][:, 0]

    edges = [Edge("A", "B", guard, +1, hysteresis=0.1), Edge("B", "A", guard, -1, dwell=0.05),
             Edge("B", "C", None, dwell=0.2, priority=1), Edge("C", "A", guard, +1)]
    runs = []
    for kernel in ("c", "numpy"):
        d = Diagram([Source("src", outputs={"g": (5, 1)}),
                     HybridFamily("fam", 5, ["A", "B", "C"], edges, "A", inputs={"g": (5, 1)},
                                  feedthrough=True, kernel=kernel)])
        d.connect("src.g", "fam.g")
        tr = Master(d, 0.01).run(1.5)
        runs.append((tr.modes["fam"].tolist(), [(j.t, j.instance, j.edge) for j in tr.jumps]))
    if runs[0] != runs[1]:
        raise ValueError("the compiled hybrid-family round gives other modes or jumps than "
                         "numpy's")


register("family", FAMILY, ["k_family_round"], "hycosim.automaton.family.HybridFamily.settle",
         selftest=_family_selftest)
