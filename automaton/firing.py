"""The firing rules of hybrid automata, once, for one instance or N at a time.

:class:`~automaton.hybrid.HybridAutomaton` (one instance, its guards scalar) and
:class:`~automaton.family.HybridFamily` (N instances, guards vectorised) both keep
their discrete state in a :class:`Firing` and take their jumps through it; the
compiled round of a family (``automaton/native/family.c``) is the accelerated twin of
:meth:`Firing.round` (it works on the same arrays, in place).

The rules
---------
Enabled. An edge with direction ``d`` (+1 or -1) and hysteresis band ``b >= 0`` is
enabled for an instance where ``phi = d*g - b > 0``, ``g`` the instance's guard value.
A NaN ``phi`` is neither enabled nor not: an error, raised by the owner.

Arming. An edge is armed for an instance unless it is the edge that instance took
last and its guard has not been seen not enabled (``phi <= 0``) since; entering a mode
arms every other edge. So a reset that leaves the state inside the guard just taken
does not take it again.

Ready. An edge may fire for an instance when armed and the instance has been
``dwell`` seconds in the edge's source mode (``1e-12`` s of slack for rounding).

Choice. Edges are visited in firing order, the highest ``priority`` first, then the
one declared first; an instance takes the first edge out of its mode that is ready and
enabled (a guarded edge) or just ready (a timed edge, no guard), and the edges after
it are not visited for it in that round (their arming waits for the next round).

Rounds. A round reads each guard it visits once, all before any of its jumps (the
jumps of a round are simultaneous), then takes the chosen jumps: modes, entry times,
counters, arming; the owner applies the resets, records the jumps (each with its
``phi`` before the reset, :meth:`Firing.record`, the same for one instance or N) and runs
its hooks.
Rounds repeat at the same instant until none fires (cascades). An instance's jumps
are counted in clusters: a jump more than ``zeno_window`` seconds after its cluster's
first starts a new one (a family's window is 0: one instant); a cluster of more than
``max_jumps`` jumps is Zeno, raised by the owner once that jump is taken.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Sequence, cast

import numpy as np

from .validate import nonnegative_float, positive_int

if TYPE_CHECKING:  # the edges are read, not built, here (hybrid.py imports this module)
    from .hybrid import Edge

__all__ = ["Firing"]


#: ``value(i) -> (g, has_nan)``: edge ``i``'s guard values (N,) in this round (a float
#: for one instance)
Values = Callable[[int], "tuple[np.ndarray | float, bool]"]
#: ``nan(i, t, idx)``: raise for the instances ``idx`` whose guard of edge ``i`` is NaN
NanError = Callable[[int, float, np.ndarray], None]


def _first(a: np.ndarray) -> Any:
    return a.item(0)


def _whole(a: np.ndarray) -> np.ndarray:
    return a


class Firing:
    """The discrete state of N instances of one automaton and the rules that move it.

    Parameters
    ----------
    edges : sequence of :class:`~automaton.hybrid.Edge`
        Checked by the owner (:func:`~automaton.hybrid.check_edges`).
    mode_names : sequence of str
    init : sequence of int
        The initial mode index of each instance (N = its length).
    max_jumps : int
        Most jumps of one instance in one cluster.
    zeno_window : float
        Width of a cluster, seconds (0: one instant).

    Attributes
    ----------
    mode_index, t_entry, jump_count : ndarray (N,)
        Mode, time of entry into it, jumps taken; updated in place, never replaced (the
        compiled round holds their addresses).
    armed : ndarray (E, N) of bool
        Per edge (rows contiguous, for the compiled round) and instance.
    order : list of int
        The edges in firing order.
    out : list of list of int
        Per mode, its edges in firing order.
    """

    def __init__(self, edges: Sequence[Edge], mode_names: Sequence[str], init: Sequence[int],
                 *, max_jumps: int = 50, zeno_window: float = 0.0):
        self.edges = list(edges)
        self.max_jumps = positive_int("max_jumps", max_jumps)
        self.zeno_window = nonnegative_float("zeno_window", zeno_window)
        ix = {m: i for i, m in enumerate(mode_names)}
        E = len(self.edges)
        self.order = sorted(range(E), key=lambda i: (-self.edges[i].priority, i))
        self.out: list[list[int]] = [[i for i in self.order if ix[self.edges[i].source] == q]
                                     for q in range(len(mode_names))]
        # int64 throughout: the compiled round reads these arrays as int64_t
        self.src = np.array([ix[e.source] for e in self.edges], dtype=np.int64)
        self.dst = np.array([ix[e.target] for e in self.edges], dtype=np.int64)
        self.direction = np.array([float(e.direction) for e in self.edges])
        self.init = np.array(init, dtype=np.int64).reshape(-1)
        N = self.init.size
        # hysteresis and dwell per edge and instance (E, N): an edge may give one per
        # instance (tuning groups in one fleet), as the compiled round reads them
        self.hysteresis = np.array([np.broadcast_to(np.asarray(e.hysteresis, dtype=float), (N,))
                                    for e in self.edges]).reshape(E, N)
        self.dwell = np.array([np.broadcast_to(np.asarray(e.dwell, dtype=float), (N,))
                               for e in self.edges]).reshape(E, N)
        # Python scalars of the same where an edge has one value (numpy scalars are slower
        # in the per-edge loop), its (N,) array where it has one per instance.
        self._src, self._dst = self.src.tolist(), self.dst.tolist()

        def per_edge(v, row):
            return float(v) if np.ndim(v) == 0 or N == 1 else row

        self._d = [e.direction for e in self.edges]
        self._b = [per_edge(e.hysteresis, self.hysteresis[i]) for i, e in enumerate(self.edges)]
        self._dw = [per_edge(e.dwell, self.dwell[i]) for i, e in enumerate(self.edges)]
        # whether an edge's dwell test can matter (a zero dwell passes it anyway)
        self._dwells = [bool(np.any(np.asarray(d) > 0.0)) for d in self._dw]
        # d g - b is g itself for d = +1 and b = 0, bit for bit: a band per instance with
        # zeros gives the same phi as the plain edge
        self._plain = [e.direction == 1 and isinstance(b, float) and b == 0.0
                       for e, b in zip(self.edges, self._b, strict=True)]
        self.mode_index = self.init.copy()
        self.t_entry = np.full(N, -np.inf)
        self.jump_count = np.zeros(N, dtype=np.int64)
        self.armed = np.ones((E, N), dtype=bool)
        self._rows = list(self.armed)  # views of its rows (1-d indexing is the cheaper)
        self._fired = np.full(N, -1, dtype=np.int64)
        self._cluster_t = np.full(N, -np.inf)
        self._cluster_n = np.zeros(N, dtype=np.int64)

    # -- state --------------------------------------------------------------------------------
    def reset(self, t0: float = -np.inf) -> None:
        """Every instance in its initial mode since ``t0``, every edge armed, no jumps."""
        self.mode_index[:] = self.init
        self.t_entry[:] = t0
        self.jump_count[:] = 0
        self.armed[:] = True
        self._cluster_t[:] = -np.inf
        self._cluster_n[:] = 0

    def get_state(self) -> tuple:
        return (self.mode_index.copy(), self.t_entry.copy(), self.jump_count.copy(),
                self.armed.copy(), self._cluster_t.copy(), self._cluster_n.copy())

    def set_state(self, state: tuple) -> None:
        (self.mode_index[:], self.t_entry[:], self.jump_count[:], self.armed[:],
         self._cluster_t[:], self._cluster_n[:]) = state

    # -- the rules ----------------------------------------------------------------------------
    def phi(self, i: int, g):
        """``direction * g - hysteresis`` of edge ``i`` (> 0: enabled), scalar or array."""
        return g if self._plain[i] else self._d[i] * g - self._b[i]

    def record(self, i: int, g):
        """What a jump record of edge ``i`` holds (:attr:`~automaton.trace.Jump.guard`): the
        signed distance past the threshold, ``phi = direction * g - hysteresis`` (> 0 for a
        jump on a guard), for a guard value ``g`` (scalar or array); a timed edge
        (``g`` None) has none: 0.0."""
        return 0.0 if g is None else self.phi(i, g)

    def ready(self, i: int, t: float, k: Any = slice(None)):
        """Edge ``i`` is armed and its dwell has passed (whatever the mode), for instance
        ``k`` (an int: a bool) or all (an (N,) bool array, not to be written to)."""
        r = self._rows[i][k]
        if self._dwells[i]:
            dw = self._dw[i] if isinstance(self._dw[i], float) else self._dw[i][k]
            return r & (t - self.t_entry[k] >= dw - 1e-12)
        return r

    def select(self, t: float, value: Values, nan: NanError) -> tuple[np.ndarray, int]:
        """The choice of one round: per instance the edge it takes, -1 for none, and how
        many take one (no jump is taken here); the guards' arming is updated in place.
        ``value(i)`` gives edge ``i``'s guard values, asked only for edges some instance
        still visits."""
        mode, rows = self.mode_index, self._rows
        N = mode.size
        # One instance: Python scalars (get = its element) instead of (1,) arrays, the same
        # expressions (& | > ^ act alike on bools and bool arrays); it visits only its
        # mode's edges (the others cannot apply to it).
        one = N == 1
        k: Any = 0 if one else slice(None)
        get: Callable[[np.ndarray], Any] = _first if one else _whole
        count: Callable[[Any], Any] = bool if one else np.count_nonzero
        q, t_entry = get(mode), get(self.t_entry)
        fired = self._fired  # reused: a round's choice is used up before the next round
        fired.fill(-1)
        free: Any = None  # instances without a jump in this round yet
        n = 0
        for i in (self.out[q] if one else self.order):
            here = q == self._src[i]
            if free is not None:
                here = here & free
            if not count(here):
                continue
            row = rows[i]
            if self.edges[i].guard is None:
                fire = here & get(row)
            else:
                g, has_nan = value(i)
                phi = self.phi(i, g)
                on = phi > 0.0  # False where NaN
                if has_nan:
                    bad = np.flatnonzero(here & np.isnan(phi))
                    if bad.size:
                        nan(i, t, bad)
                armed = get(row) | (here > on)  # here and seen not enabled: armed again
                row[k] = armed
                fire = here & on & armed
            if self._dwells[i]:
                fire = fire & (t - t_entry >= self._dw[i] - 1e-12)
            m = int(count(fire))
            if m:
                fired[fire] = i  # a True scalar index (N = 1) selects the whole array
                n += m
                if n == N:  # every instance has its edge: none left to visit
                    break
                free = fire ^ True if free is None else free & (fire ^ True)
        return fired, n

    def jump(self, i: int, idx, t: float) -> None:
        """Instances ``idx`` take edge ``i`` at ``t``: mode, entry time, counter, arming."""
        self.mode_index[idx] = self._dst[i]
        self.t_entry[idx] = t
        self.jump_count[idx] += 1
        self.armed[:, idx] = True
        self.armed[i, idx] = False

    def take(self, fired: np.ndarray, t: float) -> None:
        """Take the jumps a round chose (:meth:`select`)."""
        for i, idx in self.taken(fired):
            self.jump(i, idx, t)

    def taken(self, fired: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """``(edge, instances)`` of a round's jumps, edges in firing order."""
        return [(i, idx) for i in self.order if (idx := np.flatnonzero(fired == i)).size]

    def round(self, t: float, value: Values, nan: NanError) -> np.ndarray | None:
        """One round (:meth:`select`, :meth:`take`): its ``fired``, or None if none fires."""
        fired, n = self.select(t, value, nan)
        if not n:
            return None
        self.take(fired, t)
        return fired

    def count(self, idx, t: float) -> np.ndarray:
        """Count jumps of instances ``idx`` at ``t`` in their clusters; the instances whose
        cluster now holds more than ``max_jumps`` (Zeno)."""
        new = np.zeros(self.mode_index.size, dtype=bool)
        new[idx] = True
        jumped = new.copy()
        new &= t - self._cluster_t > self.zeno_window
        self._cluster_t[new] = t
        self._cluster_n[new] = 0
        self._cluster_n[jumped] += 1
        return np.flatnonzero(jumped & (self._cluster_n > self.max_jumps))

    def count_at(self, k: np.ndarray, t: float) -> np.ndarray:
        """:meth:`count` for the instances ``k`` (distinct indices, ascending), by their
        indices: the same counts and result, at a cost in the instances that jumped, not
        in the family's size."""
        fresh = k[t - self._cluster_t[k] > self.zeno_window]
        self._cluster_t[fresh] = t
        self._cluster_n[fresh] = 0
        self._cluster_n[k] += 1
        return k[self._cluster_n[k] > self.max_jumps]

    def cluster_size(self, k: int) -> int:
        """The jumps in instance ``k``'s present cluster."""
        return int(self._cluster_n[k])

    def settle(self, t: float, value: Values | None, nan: NanError,
               taken: Callable[[int, np.ndarray], None],
               zeno: Callable[[float, np.ndarray], Exception],
               round_: Callable[[float], np.ndarray | None] | None = None) -> None:
        """Rounds at ``t`` until none fires: :meth:`round` with ``value`` and ``nan``, or
        ``round_(t)`` that chooses and takes a round's jumps its own way (the compiled
        twin, or fresh guard values per round) and returns ``fired``. ``taken(i, idx)`` is
        the owner's part of each edge's jumps (resets, records, hooks); ``zeno(t, idx)``
        makes the error for the instances ``idx`` past ``max_jumps``."""
        while (fired := self.round(t, cast(Values, value), nan) if round_ is None
               else round_(t)) is not None:
            for i, idx in self.taken(fired):
                taken(i, idx)
            over = self.count(fired >= 0, t)
            if over.size:
                raise zeno(t, over)
