"""Algebraic loops solved by iteration: the schedule of a diagram's blocks with its loops
grouped, and the solver of one loop at one time.

A *loop* is a strongly connected set of blocks in the graph of the connections into
blocks whose outputs depend on their inputs at the same instant (direct feedthrough;
during initialisation, an FMU's initial unknowns). :func:`schedule` orders a diagram's
blocks with each loop as one group, in dependency order (declaration order where the
edges leave a choice). :class:`AlgebraicLoop` solves a loop at one time: its *tear
variables* are the inputs of its blocks wired from blocks of the loop, ``U``; one
evaluation ``Phi(U)`` sets them, computes every block of the loop and reads the wires
back. The solution ``U = Phi(U)`` is sought by fixed-point iteration with relaxation
and, when that does not contract fast, by Newton's method on ``Phi(U) - U`` whose
Jacobian is assembled block by block (each block's output sensitivities to its own tear
inputs, by finite differences, through the wires' transforms). The next solve of the
loop starts with chord steps on that Jacobian (one step solves a linear loop) and
assembles a new one only when they stall. Converged means
``max|Phi(U) - U| <= tol * (1 + max|U|)``.
"""

from __future__ import annotations

import heapq
from typing import Callable, Iterable, Sequence

import numpy as np

from .block import Block
from .exceptions import ParameterError, SimulationError

__all__ = ["AlgebraicLoop", "LoopStats", "schedule"]


def schedule(blocks: dict[str, Block], connections: Iterable, names: Sequence[str],
             depends: Callable[[Block], bool]) -> list[tuple[str, ...]]:
    """The blocks ``names`` in evaluation order, each loop one group (a tuple of more
    than one name, or one name wired to itself), the others groups of one.

    An edge ``a -> b`` is a connection from ``a`` into ``b`` with ``depends(b)``. The
    order is Kahn's, the earliest declared ready group first; networkx condenses the
    loops only when there are any (its import costs a short run's start-up).
    """
    inside = set(names)
    index = {n: i for i, n in enumerate(names)}
    succ: dict[str, set[str]] = {n: set() for n in names}
    for c in connections:
        if c.src in inside and c.dst in inside and depends(blocks[c.dst]):
            succ[c.src].add(c.dst)
    order = kahn(list(names), {n: succ[n] - {n} for n in names}, index)
    if len(order) == len(names):
        return [(n,) for n in order]
    import networkx as nx

    g = nx.DiGraph()
    g.add_nodes_from(names)
    g.add_edges_from((a, b) for a, bs in succ.items() for b in bs if a != b)
    comps = [sorted(c, key=index.__getitem__) for c in nx.strongly_connected_components(g)]
    of = {n: k for k, c in enumerate(comps) for n in c}
    csucc: dict[int, set[int]] = {k: set() for k in range(len(comps))}
    for a, bs in succ.items():
        for b in bs:
            if of[a] != of[b]:
                csucc[of[a]].add(of[b])
    first = {k: index[c[0]] for k, c in enumerate(comps)}
    return [tuple(comps[k]) for k in kahn(list(range(len(comps))), csucc, first)]


def is_loop(group: tuple[str, ...], blocks: dict[str, Block], connections: Iterable,
            depends: Callable[[Block], bool]) -> bool:
    """Whether a group of :func:`schedule` is a loop (more than one block, or a block
    whose output feeds its own input with direct feedthrough)."""
    if len(group) > 1:
        return True
    n = group[0]
    return depends(blocks[n]) and any(c.src == n and c.dst == n for c in connections)


def kahn(nodes: list, succ: dict, index: dict) -> list:
    """Kahn's order of ``nodes`` (``succ``: node -> its successors), the smallest
    ``index`` first among the ready ones; shorter than ``nodes`` when they hold a cycle
    (the nodes left out are the ones on or after it)."""
    indeg = dict.fromkeys(nodes, 0)
    for n in nodes:
        for m in succ[n]:
            indeg[m] += 1
    ready = [(index[n], n) for n in nodes if indeg[n] == 0]
    heapq.heapify(ready)
    order = []
    while ready:
        _, n = heapq.heappop(ready)
        order.append(n)
        for m in succ[n]:
            indeg[m] -= 1
            if indeg[m] == 0:
                heapq.heappush(ready, (index[m], m))
    return order


class LoopStats:
    """How a loop's solves went: the largest number of iterations and residual seen, the
    number of solves, and which methods converged (``fixed-point``, ``newton``)."""

    __slots__ = ("blocks", "solves", "max_iterations", "max_residual", "methods", "last")

    def __init__(self, blocks: Sequence[str]):
        self.blocks = list(blocks)
        self.solves = 0
        self.max_iterations = 0
        self.max_residual = 0.0
        self.methods: dict[str, int] = {}
        self.last: dict = {}

    def add(self, iterations: int, residual: float, method: str) -> None:
        self.solves += 1
        self.max_iterations = max(self.max_iterations, iterations)
        self.max_residual = max(self.max_residual, residual)
        self.methods[method] = self.methods.get(method, 0) + 1
        self.last = {"iterations": iterations, "residual": residual, "method": method}

    def as_dict(self) -> dict:
        return {"blocks": self.blocks, "solves": self.solves,
                "max_iterations": self.max_iterations, "max_residual": self.max_residual,
                "methods": dict(self.methods)}


class AlgebraicLoop:
    """One algebraic loop of blocks, solved at a time by iteration.

    Parameters
    ----------
    members : sequence of Block
        The loop's blocks, in evaluation order.
    wires : sequence of (dst Block, input dict, input port, src Block, source reader,
        source port)
        Every wire into a member; ``source reader[port]`` is the (transformed) value. A
        wire from a member is a tear variable.
    tol : float
        Converged when ``max|Phi(U) - U| <= tol * (1 + max|U|)``.
    max_iter : int
        Iterations of each method (fixed point, then Newton).
    relax : float
        Relaxation of the fixed-point iteration, in (0, 1].
    evaluate : callable(Block, float)
        Computes a block's outputs at ``t`` from its inputs (``Block.output``; an FMU's
        initialisation-mode output in initialisation).
    restore : sequence of Block
        Members whose evaluation changes their state (a hybrid automaton's jump):
        their state is taken before the solve and restored before every evaluation.
    label : str
        How errors name the loop (``"a -> b -> a"``).
    """

    def __init__(self, members: Sequence[Block], wires: Sequence[tuple], *, tol: float,
                 max_iter: int, relax: float, evaluate: Callable[[Block, float], None],
                 restore: Sequence[Block] = (), label: str = ""):
        if not 0.0 < relax <= 1.0:
            raise ParameterError(f"`loop_relax` must be in (0, 1]; got {relax!r}.")
        self.members = list(members)
        ids = {id(b) for b in self.members}
        self.external = [(u, ip, y, op) for b, u, ip, src, y, op in wires if id(src) not in ids]
        self.tears = [(b, u, ip, src, y, op) for b, u, ip, src, y, op in wires
                      if id(src) in ids]
        self.tol, self.max_iter, self.relax = float(tol), int(max_iter), float(relax)
        self.evaluate = evaluate
        self.restore = list(restore)
        self.label = label or " -> ".join(b.name for b in self.members)
        self.stats = LoopStats([b.name for b in self.members])
        self._slices: list[slice] | None = None
        self._J: np.ndarray | None = None  # d(Phi(U) - U)/dU of the last Newton solve
        self._shapes: list[tuple] = []
        self._dtypes: list = []

    # -- the tear vector ----------------------------------------------------------------------
    def _layout(self) -> None:
        slices, shapes, dtypes, at = [], [], [], 0
        for _, u, ip, _, _, _ in self.tears:
            v = np.asarray(u[ip])
            slices.append(slice(at, at + v.size))
            shapes.append(v.shape)
            dtypes.append(v.dtype if v.dtype.kind in "fiu" else np.dtype(float))
            at += v.size
        self._slices, self._shapes, self._dtypes, self.n = slices, shapes, dtypes, at

    def _gather_inputs(self) -> np.ndarray:
        return np.concatenate([np.asarray(u[ip], dtype=float).ravel()
                               for _, u, ip, *_ in self.tears]) if self.tears else np.zeros(0)

    def _gather_wires(self) -> np.ndarray:
        return np.concatenate([np.asarray(y[op], dtype=float).ravel()
                               for *_, y, op in self.tears]) if self.tears else np.zeros(0)

    def _scatter(self, U: np.ndarray) -> None:
        assert self._slices is not None
        for (_, u, ip, *_), s, shape, dt in zip(self.tears, self._slices, self._shapes,
                                                self._dtypes, strict=True):
            u[ip] = U[s].reshape(shape).astype(dt)

    def _phi(self, U: np.ndarray, t: float) -> np.ndarray:
        self._scatter(U)
        for b in self.members:
            self._eval(b, t)
        return self._gather_wires()

    def _eval(self, b: Block, t: float) -> None:
        if self.restore and b in self._snap:
            b.set_state(self._snap[b])
        self.evaluate(b, t)

    # -- the solve ----------------------------------------------------------------------------
    def solve(self, t: float, due: Callable[[Block], bool] | None = None) -> None:
        """Solve the loop at ``t`` from the current inputs (the first guess) and leave
        every member evaluated at the solution. ``due``: members not due keep their
        outputs (a sampled block between its samples)."""
        if self._slices is None:
            self._layout()
        for u, ip, y, op in self.external:
            u[ip] = y[op]
        self._snap = {b: b.get_state() for b in self.restore}
        members = self.members
        if due is not None:
            self.members = [b for b in members if due(b)]
        try:
            self._solve(t)
        finally:
            self.members = members

    def _solve(self, t: float) -> None:
        U = self._gather_inputs()
        tol = self.tol
        # iterates far beyond the first guess's scale diverge, whatever their relative
        # residual says (a runaway iterate's looks small)
        bound = 1e8 * (1.0 + _norm(U))
        best: list = [np.inf, U]

        def at(V: np.ndarray) -> tuple[np.ndarray, float]:
            """The residual at ``V`` and its relative size; the best point kept."""
            F = self._phi(V, t) - V
            if _norm(F) < best[0]:
                best[:] = [_norm(F), V]
            return F, _norm(F) / (1.0 + _norm(V))

        F, r = at(U)
        if r <= tol:
            self.stats.add(0, r, "fixed-point")
            return
        it = 0
        if self._J is not None:
            # the last solve's Jacobian (a chord method): one step solves a linear loop,
            # a few a mildly nonlinear one; a fresh Jacobian below when it stalls
            while r > tol and it < self.max_iter and _norm(U) <= bound:
                it += 1
                U = U + np.linalg.solve(self._J, -F)
                F, r_new = at(U)
                stalled, r = not r_new < 0.1 * r, r_new
                if stalled:
                    break
            if r <= tol and _norm(U) <= bound:
                self.stats.add(it, r, "newton")
                return
            U = best[1]
            F, r = at(U)
        # fixed point with relaxation while it contracts fast (the residual a tenth of
        # the last one): a slower rate costs more evaluations than Newton's Jacobian
        slow = 0
        while r > tol and it < self.max_iter and slow < 2 and _norm(U) <= bound:
            it += 1
            U = U + self.relax * F
            F, r_new = at(U)
            slow = slow + 1 if not r_new < 0.1 * r else 0
            r = r_new
        if r <= tol and _norm(U) <= bound:
            self.stats.add(it, r, "fixed-point")
            return
        # Newton from the best point, the Jacobian assembled block by block
        U = best[1]
        F, r = at(U)
        newton, why = 0, ""
        while r > tol and newton < self.max_iter:
            newton += 1
            J = self._jacobian(U, t) - np.eye(self.n)
            if not np.all(np.isfinite(J)) or np.linalg.cond(J) > 1e12:
                why = "; its Jacobian is singular"
                break
            self._J = J
            U = U + np.linalg.solve(J, -F)
            F, r = at(U)
            if not np.isfinite(r) or _norm(U) > bound:
                why = "; the iterates diverge"
                r = float("inf") if not np.isfinite(r) else r
                break
        if r <= tol and not why:
            self.stats.add(it + newton, r, "newton")
            return
        self._J = None
        raise SimulationError(
            f"the algebraic loop {self.label} did not converge at t = {t:.6g} s: residual "
            f"{r:.3g} after {it} fixed-point and {newton} Newton iterations (tolerance "
            f"{tol:g}){why}.", t=t, block=self.members[0].name if self.members else None)

    def _jacobian(self, U: np.ndarray, t: float) -> np.ndarray:
        """d Phi / d U at ``U``: the tear inputs of one block perturbed at a time, that
        block alone re-evaluated, the change read through the wires from it."""
        assert self._slices is not None
        base = self._phi(U, t)
        J = np.zeros((self.n, self.n))
        rows: dict[int, list[int]] = {}
        for (_, _, _, src, _, _), s in zip(self.tears, self._slices, strict=True):
            rows.setdefault(id(src), []).extend(range(s.start, s.stop))
        cols: dict[int, list[int]] = {}
        for (dst, *_), s in zip(self.tears, self._slices, strict=True):
            cols.setdefault(id(dst), []).extend(range(s.start, s.stop))
        for b in self.members:
            out_rows = rows.get(id(b), [])
            for j in cols.get(id(b), []):
                eps = 1.49e-8 * max(1.0, abs(U[j]))
                Up = U.copy()
                Up[j] += eps
                self._scatter(Up)
                self._eval(b, t)
                col = (self._gather_wires() - base) / eps
                J[out_rows, j] = col[out_rows]
            # back to the base point for this block
            self._scatter(U)
            self._eval(b, t)
        return J


def _norm(x: np.ndarray) -> float:
    return float(np.max(np.abs(x))) if x.size else 0.0
