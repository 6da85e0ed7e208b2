"""Formation topologies (D7): the matrices of eq. (21), Assumption 4, sensing
range (Definition 1), isolated agents (Definition 4), and topology files.

Convention: ``adjacency[i, j] = a_ij != 0`` when agent *i* takes information
from agent *j* (information flows along the networkx edge ``j -> i`` of a
directed graph); ``pinning[i] = b_i > 0`` marks a leader (Definition 2), which
sees the reference. Agents are indexed 0..N-1 in the order of the file (or of
the ids' natural order, see :func:`load_topology`); each also has an ``id``
(the file's node name, default its index) and a ``label``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from hycosim.automaton.exceptions import ParameterError, ShapeError
from hycosim.automaton.validate import positive_float, positive_int

if TYPE_CHECKING:  # networkx is imported where a function needs it (start-up time)
    import networkx as nx

__all__ = [
    "BUILTIN",
    "MAX_WEIGHT",
    "Topology",
    "TopologyLog",
    "build_topology",
    "complete",
    "grid",
    "line",
    "load_topology",
    "natural_key",
    "paper_topology",
    "random_geometric",
    "ring",
    "sensing_topology",
    "star",
]

#: Largest accepted edge weight or pinning gain: above it the row sums of G lose every
#: digit of the smaller weights in double precision (and 1e308 overflows to inf).
MAX_WEIGHT = 1e12


def natural_key(text: str) -> list:
    """Sort key that orders ``n2`` before ``n10`` (digit runs compare as numbers)."""
    return [(0, int(p), "") if p.isdigit() else (1, 0, p) for p in re.split(r"(\d+)", str(text))
            if p]


class Topology:
    """A weighted interaction graph with leaders (pinning gains).

    The graph is kept sparse (its edges, row by row): the checks, the reachability of
    every agent from a leader and Assumption 4 by the graph condition cost O(N + E),
    so a ring of 16 384 agents needs neither an N x N matrix nor its time. The dense
    matrices (:attr:`adjacency`, :attr:`G`) are built when asked for, and cached.

    Parameters
    ----------
    adjacency : array (N, N) or scipy.sparse matrix
        ``a_ij >= 0``, zero diagonal; symmetric unless ``directed``.
    pinning : array (N,) or float
        ``b_i >= 0``; ``b_i > 0`` marks a leader.
    directed : bool
    name : str
    ids, labels : sequence of str, optional
        Node ids (as written in a file; default ``"0".."N-1"``) and display labels
        (default the ids). Every plot and report shows the ids.
    """

    def __init__(self, adjacency, pinning, directed: bool = False, name: str = "custom",
                 ids=None, labels=None):
        dense = None
        if hasattr(adjacency, "tocoo"):  # scipy.sparse, without importing it here
            coo = adjacency.tocoo()
            shape = tuple(coo.shape)
            n = shape[0]
            rows, cols, w = (np.asarray(coo.row, np.int64), np.asarray(coo.col, np.int64),
                             np.asarray(coo.data, dtype=float))
        else:
            dense = np.array(adjacency, dtype=float)
            shape = dense.shape
            n = shape[0] if dense.ndim == 2 else 0
            if dense.ndim == 2 and shape == (n, n):
                rows, cols = np.nonzero(dense)
                w = dense[rows, cols]
        if len(shape) != 2 or shape != (n, n) or n < 1:
            raise ShapeError(f"`adjacency` must be a square (N, N) matrix; got shape {shape}.")
        self._setup(n, rows, cols, w, pinning, directed, name, ids, labels, dense)

    @classmethod
    def from_edges(cls, n: int, rows, cols, weights=1.0, pinning=0.0, directed: bool = False,
                   name: str = "custom", ids=None, labels=None) -> Topology:
        """From the entries ``a[rows[k], cols[k]] = weights[k]`` of an N x N adjacency
        (repeated entries add up), in O(N + E): no N x N matrix is made."""
        n = positive_int("n", n)
        rows = np.asarray(rows, dtype=np.int64).ravel()
        cols = np.asarray(cols, dtype=np.int64).ravel()
        w = np.broadcast_to(np.asarray(weights, dtype=float), rows.shape).copy() \
            if np.ndim(weights) == 0 else np.asarray(weights, dtype=float).ravel()
        if not rows.shape == cols.shape == w.shape:
            raise ShapeError(f"`rows`, `cols` and `weights` must have one length; got "
                             f"{rows.size}, {cols.size} and {w.size}.")
        bad = (rows < 0) | (rows >= n) | (cols < 0) | (cols >= n)
        if bad.any():
            k = int(np.argmax(bad))
            raise ParameterError(f"edge indices must lie in [0, {n - 1}]; got ({int(rows[k])}, "
                                 f"{int(cols[k])}).")
        topo = cls.__new__(cls)
        topo._setup(n, rows, cols, w, pinning, directed, name, ids, labels, None)
        return topo

    def _setup(self, n, rows, cols, w, pinning, directed, name, ids, labels, dense) -> None:
        """Check and store the entries (rows, cols, w) of the adjacency: O(E log E)."""
        p = np.array(pinning, dtype=float)
        if p.ndim > 1 or (p.ndim == 1 and p.shape != (n,)):
            raise ShapeError(f"`pinning` must be a number or {n} numbers (one per agent); got "
                             f"shape {p.shape}.")
        b = np.broadcast_to(p, (n,)).copy()
        rows, cols, w = _canonical(n, rows, cols, w)
        for what, v, where in (("`adjacency` weights", w, lambda k: [int(rows[k]), int(cols[k])]),
                               ("`pinning` gains", b, lambda k: [int(k)])):
            bad = ~np.isfinite(v) | (v < 0) | (v > MAX_WEIGHT)
            if bad.any():
                k = int(np.argmax(bad))
                raise ParameterError(f"{what} must be finite numbers in [0, {MAX_WEIGHT:g}]; got "
                                     f"{v[k]!r} at index {where(k)}.")
        loop = rows == cols
        if loop.any():
            k = int(np.argmax(loop))
            i = int(rows[k])
            raise ParameterError(f"`adjacency` must have a zero diagonal (no self-loops); got "
                                 f"a_{i}{i} = {w[k]:g}.")
        if not directed:
            # a - a' over the union of both patterns, row-major: the first asymmetric entry
            r2, c2, diff = _canonical(n, np.concatenate([rows, cols]),
                                      np.concatenate([cols, rows]), np.concatenate([w, -w]),
                                      keep_zeros=True)
            if diff.any():
                tol = 1e-12 * max(1.0, float(np.abs(w).max(initial=0.0)))
                asym = np.abs(diff) > tol
                if asym.any():
                    k = int(np.argmax(asym))
                    i, j = int(r2[k]), int(c2[k])
                    key = rows * n + cols
                    aij, aji = _entry(key, w, i * n + j), _entry(key, w, j * n + i)
                    raise ParameterError(
                        f"`adjacency` must be symmetric for an undirected topology (Assumption "
                        f"3); got a[{i}, {j}] = {aij:g} but a[{j}, {i}] = {aji:g}. For a directed "
                        f"graph pass --directed (directed=True).")
                rows, cols, w = _canonical(n, np.concatenate([rows, cols]),
                                           np.concatenate([cols, rows]),
                                           0.5 * np.concatenate([w, w]))
                dense = None
        ids = tuple(str(i) for i in range(n)) if ids is None else tuple(map(str, ids))
        labels = ids if labels is None else tuple(map(str, labels))
        if len(ids) != n or len(set(ids)) != n:
            raise ParameterError(f"`ids` must be {n} distinct names; got {list(ids)[:10]}.")
        if len(labels) != n:
            raise ParameterError(f"`labels` must be {n} names; got {len(labels)}.")
        for a in (b, rows, cols, w):
            a.setflags(write=False)
        self.pinning, self.directed, self.name = b, bool(directed), str(name)
        self.ids, self.labels = ids, labels
        self._n, self._rows, self._cols, self._w = n, rows, cols, w
        self._cache: dict = {}
        if dense is not None:
            dense.setflags(write=False)
            self._cache["A"] = dense

    def _replace(self, pinning=None, name=None) -> Topology:
        """The same (already checked) graph with other pinning gains or name."""
        t = Topology.__new__(Topology)
        b = self.pinning if pinning is None else pinning
        t.pinning, t.directed, t.name = b, self.directed, self.name if name is None else name
        t.ids, t.labels = self.ids, self.labels
        t._n, t._rows, t._cols, t._w = self._n, self._rows, self._cols, self._w
        t._cache = {k: self._cache[k] for k in ("A", "T", "id_index") if k in self._cache}
        return t

    def __repr__(self) -> str:
        return (f"Topology(name={self.name!r}, agents={self.n}, edges={self.n_edges()}, "
                f"directed={self.directed}, leaders={len(self.leaders)})")

    # -- the matrices of eq. (21) -------------------------------------------------------------
    @property
    def n(self) -> int:
        return self._n

    @property
    def adjacency(self) -> np.ndarray:
        """The dense adjacency (N, N), read-only (built on first use: N^2 memory)."""
        if "A" not in self._cache:
            A = np.zeros((self.n, self.n))
            A[self._rows, self._cols] = self._w
            A.setflags(write=False)
            self._cache["A"] = A
        return self._cache["A"]

    def csr(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The adjacency row by row: ``(indptr, indices, weights)``; row i's nonzeros
        ``a_ij`` are ``weights[indptr[i]:indptr[i+1]]`` at ``j = indices[...]``."""
        ptr = np.zeros(self.n + 1, dtype=np.int64)
        np.cumsum(np.bincount(self._rows, minlength=self.n), out=ptr[1:])
        return ptr, self._cols, self._w

    def degree(self) -> np.ndarray:
        """The weighted in-degree ``sum_j a_ij`` of every agent (the diagonal of G^D)."""
        return np.bincount(self._rows, weights=self._w, minlength=self.n)

    @property
    def GA(self) -> np.ndarray:
        return self.adjacency

    @property
    def GD(self) -> np.ndarray:
        return np.diag(self.degree())

    @property
    def GL(self) -> np.ndarray:
        return np.diag(self.pinning)

    @property
    def G(self) -> np.ndarray:
        """G = G^D - G^A + G^L (eq. 21), dense (N, N)."""
        if "G" not in self._cache:
            G = -self.adjacency
            G[np.diag_indices(self.n)] += self.degree() + self.pinning
            G.setflags(write=False)
            self._cache["G"] = G
        return self._cache["G"]

    def G_sparse(self):
        """G as a ``scipy.sparse.csr_matrix`` (for large sparse graphs)."""
        import scipy.sparse as sp

        A = sp.csr_matrix((self._w, (self._rows, self._cols)), shape=(self.n, self.n))
        return (sp.diags(self.degree() + self.pinning) - A).tocsr()

    def spectrum(self) -> np.ndarray:
        """Eigenvalues of G sorted by real then imaginary part (cached). Undirected G
        is symmetric, so its spectrum is real (``eigvalsh``)."""
        if "eig" not in self._cache:
            if self.directed and not self._symmetric():
                mu = np.linalg.eigvals(self.G)
                mu = mu[np.lexsort((mu.imag, mu.real))]
            else:
                mu = np.linalg.eigvalsh(self.G).astype(complex)
            self._cache["eig"] = mu
        return self._cache["eig"]

    def _symmetric(self) -> bool:
        if not self.directed:
            return True
        r, c, w = self._transposed()
        return bool(np.array_equal(r, self._rows) and np.array_equal(c, self._cols)
                    and np.array_equal(w, self._w))

    def _transposed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The entries of the transpose, row-major (cached)."""
        if "T" not in self._cache:
            order = np.lexsort((self._rows, self._cols))
            self._cache["T"] = (self._cols[order], self._rows[order], self._w[order])
        return self._cache["T"]

    @property
    def leaders(self) -> list[int]:
        return np.flatnonzero(self.pinning > 0).tolist()

    @property
    def leader_ids(self) -> list[str]:
        return [self.ids[i] for i in self.leaders]

    def edge_set(self) -> frozenset[tuple[int, int]]:
        """Pairs ``(i, j)`` with ``a_ij != 0`` (i takes information from j)."""
        return frozenset(zip(self._rows.tolist(), self._cols.tolist(), strict=True))

    def edge_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """The agent pairs ``i < j`` joined by an edge in either direction, sorted, as
        two index arrays."""
        lo, hi = np.minimum(self._rows, self._cols), np.maximum(self._rows, self._cols)
        key = np.unique(lo * self.n + hi)
        return key // self.n, key % self.n

    def n_edges(self) -> int:
        """Edges of the graph (an undirected edge counts once)."""
        nz = int(self._w.size)
        return nz if self.directed else nz // 2

    def isolated(self) -> list[int]:
        """Agents with no neighbour (Definition 4)."""
        touched = np.zeros(self.n, bool)
        touched[self._rows] = touched[self._cols] = True
        return np.flatnonzero(~touched).tolist()

    def unreached(self) -> list[int]:
        """Agents to which no information path leads from any leader.

        Breadth-first from the leaders on the sparse graph: information flows
        j -> i for a_ij != 0, so a frontier F reaches the rows of the nonzeros in
        the columns F; each edge is looked at once, O(N + E) in all.
        """
        if "unreached" not in self._cache:
            tr, tc, _ = self._transposed()  # row j of the transpose: the i with a_ij != 0
            ptr = np.zeros(self.n + 1, dtype=np.int64)
            np.cumsum(np.bincount(tr, minlength=self.n), out=ptr[1:])
            reached = np.zeros(self.n, bool)
            frontier = np.asarray(self.leaders, dtype=np.int64)
            reached[frontier] = True
            while frontier.size:
                lo, cnt = ptr[frontier], ptr[frontier + 1] - ptr[frontier]
                total = int(cnt.sum())
                if not total:
                    break
                at = np.repeat(lo - (np.cumsum(cnt) - cnt), cnt) + np.arange(total)
                nxt = tc[at]
                nxt = np.unique(nxt[~reached[nxt]])
                reached[nxt] = True
                frontier = nxt
            self._cache["unreached"] = np.flatnonzero(~reached).tolist()
        return list(self._cache["unreached"])

    def information_graph(self) -> nx.DiGraph:
        """DiGraph with an edge ``j -> i`` for each ``a_ij != 0`` (weight a_ij)."""
        import networkx as nx

        g = nx.DiGraph()
        g.add_nodes_from(range(self.n))
        g.add_weighted_edges_from(zip(self._cols.tolist(), self._rows.tolist(),
                                      self._w.tolist(), strict=True))
        return g

    def to_networkx(self) -> nx.Graph:
        """Undirected: nx.Graph; directed: the information DiGraph. Nodes (0..N-1)
        carry ``id``, ``label``, ``pinning`` and ``leader`` attributes."""
        import networkx as nx

        g = self.information_graph() if self.directed else nx.Graph(self.information_graph())
        for i in range(self.n):
            g.nodes[i].update(id=self.ids[i], label=self.labels[i],
                              pinning=float(self.pinning[i]), leader=bool(self.pinning[i] > 0))
        return g

    def check(self) -> None:
        """Assumption 4: G positive definite (undirected) or with its spectrum
        in the open right half-plane (directed).

        Raises
        ------
        ParameterError
            Naming the agents no leader reaches, or saying there is no leader.
        """
        if not self.leaders:
            raise ParameterError(f"topology {self.name!r} has no leader (all pinning gains are "
                                 f"0): no agent sees the reference, G is singular.")
        missing = self.unreached()
        if missing:
            raise ParameterError(f"topology {self.name!r}: no leader reaches agent(s) {missing} "
                                 f"(0-based; ids {[self.ids[i] for i in missing]}); G is "
                                 f"singular and Assumption 4 fails.")
        if not self.condition_holds():
            raise ParameterError(f"topology {self.name!r}: G does not satisfy Assumption 4 "
                                 f"(smallest real part of eig(G) "
                                 f"{float(self.spectrum().real.min()):.6g}).")

    def condition_holds(self, tol: float = 1e-10) -> bool:
        """True when Assumption 4 holds.

        Up to 500 agents by the spectrum of G (smallest real part above ``tol``).
        Beyond, by the equivalent graph condition, O(N + edges): with non-negative
        weights G = L + diag(b) is positive definite (undirected) or has its spectrum
        in the open right half-plane (directed, a non-singular M-matrix) exactly when
        some leader reaches every agent.
        """
        if self.n > 500:
            return bool(self.leaders) and not self.unreached()
        return bool(np.min(self.spectrum().real) > tol)

    def with_adjacency(self, adjacency: np.ndarray, name: str | None = None) -> Topology:
        return Topology(adjacency, self.pinning, self.directed, name or self.name, self.ids,
                        self.labels)

    def _subgraph(self, keep: np.ndarray) -> Topology:
        """The subgraph of the entries ``keep`` (a bool mask over the entries, row-major),
        unchecked (a subset of checked entries): the caller keeps an undirected graph
        symmetric, as a distance test does."""
        t = self._replace()
        t._cache = {k: self._cache[k] for k in ("id_index",) if k in self._cache}
        t._rows, t._cols, t._w = self._rows[keep], self._cols[keep], self._w[keep]
        return t

    def index_of(self, token: Any) -> int:
        """The index of a node given by id (a string of :attr:`ids`, which wins) or by
        0-based index."""
        s = str(token).strip()
        if "id_index" not in self._cache:  # one dict, not a scan of the ids per leader
            self._cache["id_index"] = {v: k for k, v in enumerate(self.ids)}
        if s in self._cache["id_index"]:
            return self._cache["id_index"][s]
        if isinstance(token, (int, np.integer)) and not isinstance(token, bool) or \
                re.fullmatch(r"\d+", s):
            k = int(s)
            if 0 <= k < self.n:
                return k
        shown = ", ".join(self.ids[:12]) + (", ..." if self.n > 12 else "")
        raise ParameterError(f"`leaders`: {token!r} is neither a node id of topology "
                             f"{self.name!r} (ids: {shown}) nor a 0-based index in "
                             f"[0, {self.n - 1}].")

    def with_leaders(self, leaders: Sequence[Any], pinning: float = 1.0) -> Topology:
        """The same graph with ``leaders`` (ids or indices) pinned with gain ``pinning``."""
        b = np.zeros(self.n)
        gain = positive_float("pinning", pinning)
        for ld in leaders:
            b[self.index_of(ld)] = gain
        b.setflags(write=False)
        return self._replace(pinning=b)

    # -- constructors -------------------------------------------------------------------------
    @classmethod
    def from_networkx(cls, graph: nx.Graph, leaders: Sequence[Any] | None = (0,),
                      pinning: float = 1.0, weight: str = "weight", name: str = "custom",
                      directed: bool | None = None) -> Topology:
        """From a networkx graph, nodes in the graph's own order (their names become
        the ids; a ``label`` node attribute the labels). A DiGraph edge ``j -> i``
        means i takes information from j. ``leaders=None`` takes the nodes whose
        ``leader`` attribute is true (with their ``pinning`` attribute, if any)."""
        import networkx as nx

        nodes = list(graph.nodes)
        A = nx.to_numpy_array(graph, nodelist=nodes, weight=weight, nonedge=0.0)
        if graph.is_directed():
            A = A.T
        ids = [str(v) for v in nodes]
        labels = [str(graph.nodes[v].get("label", ids[k])) for k, v in enumerate(nodes)]
        directed = graph.is_directed() if directed is None else directed
        if leaders is None:
            b = np.array([float(graph.nodes[v].get("pinning", pinning))
                          if _truthy(graph.nodes[v].get("leader", False)) else 0.0
                          for v in nodes])
            return cls(A, b, directed, name, ids, labels)
        return cls(A, 0.0, directed, name, ids, labels).with_leaders(leaders, pinning)

    @classmethod
    def from_adjacency(cls, adjacency, leaders: Sequence[Any] = (0,), pinning: float = 1.0,
                       directed: bool = False, name: str = "custom", ids=None,
                       labels=None) -> Topology:
        A = adjacency if hasattr(adjacency, "tocoo") else np.array(adjacency, dtype=float)
        n = A.shape[0] if A.ndim == 2 else 0
        for ld in leaders:
            if isinstance(ld, (int, np.integer)) and not 0 <= ld < n:
                raise ParameterError(f"`leaders` must be 0-based agent indices in [0, {n - 1}] "
                                     f"or node ids; got {ld!r}.")
        return cls(A, 0.0, directed, name, ids, labels).with_leaders(leaders, pinning)


def _canonical(n: int, rows, cols, w, keep_zeros: bool = False):
    """Entries sorted row-major, repeated ones added up, zeros dropped (unless asked)."""
    key = np.asarray(rows, dtype=np.int64) * n + np.asarray(cols, dtype=np.int64)
    order = np.argsort(key, kind="stable")
    key, w = key[order], np.asarray(w, dtype=float)[order]
    if key.size:
        first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        if first.size != key.size:
            w = np.add.reduceat(w, first)
            key = key[first]
    if not keep_zeros:
        nz = w != 0
        key, w = key[nz], w[nz]
    return key // n, key % n, w


def _entry(key: np.ndarray, w: np.ndarray, k: int) -> float:
    """The weight at the row-major key ``k`` of sorted ``key`` (0 when absent)."""
    q = int(np.searchsorted(key, k))
    return float(w[q]) if q < key.size and key[q] == k else 0.0


def _truthy(v: Any) -> bool:
    if isinstance(v, str):
        return v.strip().lower() in ("true", "1", "yes")
    return bool(v)


def paper_topology(pinning: float = 1.0) -> Topology:
    """The paper's 4-agent graph, eq. (22), agent 1 (index 0) the leader."""
    A = np.array([[0, 1, 0, 1], [1, 0, 1, 1], [0, 1, 0, 1], [1, 1, 1, 0]], dtype=float)
    return Topology.from_adjacency(A, (0,), pinning, name="paper")


def _chain(n: int, closed: bool, directed: bool, name: str, leaders, pinning) -> Topology:
    """A path or cycle from its 2N entries, O(N): agent i hears its predecessor i-1 (and,
    undirected, its successor)."""
    i = np.arange(1, n)
    rows, cols = i, i - 1
    if closed and n > 2:
        rows, cols = np.r_[rows, 0], np.r_[cols, n - 1]
    if not directed:
        rows, cols = np.r_[rows, cols], np.r_[cols, rows]
    for ld in leaders:
        if isinstance(ld, (int, np.integer)) and not 0 <= ld < n:
            raise ParameterError(f"`leaders` must be 0-based agent indices in [0, {n - 1}] "
                                 f"or node ids; got {ld!r}.")
    return Topology.from_edges(n, rows, cols, 1.0, 0.0, directed, name).with_leaders(
        leaders, pinning)


def ring(n: int, leaders=(0,), pinning=1.0, directed: bool = False) -> Topology:
    """A cycle; ``directed``: each agent hears only its predecessor (agent 0 hears N-1)."""
    return _chain(positive_int("agents", n), True, directed, "ring", leaders, pinning)


def line(n: int, leaders=(0,), pinning=1.0, directed: bool = False) -> Topology:
    """A path; ``directed``: each agent hears only its predecessor."""
    return _chain(positive_int("agents", n), False, directed, "line", leaders, pinning)


def star(n: int, leaders=(0,), pinning=1.0, directed: bool = False) -> Topology:
    """Agent 0 at the centre (both directions of every edge)."""
    A = np.zeros((positive_int("agents", n), n))
    A[0, 1:] = A[1:, 0] = 1.0
    return Topology.from_adjacency(A, leaders, pinning, directed, "star")


def complete(n: int, leaders=(0,), pinning=1.0, directed: bool = False) -> Topology:
    """Every agent hears every other."""
    n = positive_int("agents", n)
    return Topology.from_adjacency(np.ones((n, n)) - np.eye(n), leaders, pinning, directed,
                                   "complete")


def grid(n: int, leaders=(0,), pinning=1.0, directed: bool = False) -> Topology:
    """The most nearly square grid with ``n`` nodes (rows x cols = n), row-major."""
    import networkx as nx

    n = positive_int("agents", n)
    rows = max(r for r in range(1, int(np.sqrt(n)) + 1) if n % r == 0)
    g = nx.convert_node_labels_to_integers(nx.grid_2d_graph(rows, n // rows), ordering="sorted")
    A = nx.to_numpy_array(g, nodelist=range(n))
    return Topology.from_adjacency(A, leaders, pinning, directed, "grid")


def random_geometric(n: int, leaders=(0,), pinning=1.0, directed: bool = False,
                     radius: float = 0.5, seed: int = 0) -> Topology:
    """A connected random geometric graph in the unit square (re-drawn with
    seed+1, seed+2, ... until connected, at most 100 draws)."""
    import networkx as nx

    n = positive_int("agents", n)
    for k in range(100):
        g = nx.random_geometric_graph(n, radius, seed=seed + k)
        if nx.is_connected(g):
            A = nx.to_numpy_array(g, nodelist=range(n))
            return Topology.from_adjacency(A, leaders, pinning, directed, "random")
    raise ParameterError(f"`radius` {radius} gives no connected random geometric graph of {n} "
                         f"agents in 100 draws; use a larger radius.")


BUILTIN = {"ring": ring, "line": line, "star": star, "complete": complete, "grid": grid,
           "random": random_geometric}


_BUILT: dict[tuple, Topology] = {}


def build_topology(name: str, agents: int = 4, leaders: Sequence[Any] | None = (0,),
                   pinning: float = 1.0, directed: bool = False) -> Topology:
    """A built-in topology by name (``paper`` or one of :data:`BUILTIN`), or a file.

    ``leaders`` are node ids or 0-based indices; ``None`` means the file's leaders
    (agent 0 for a built-in graph or a file that marks none).
    """
    from hycosim.automaton.exceptions import did_you_mean

    if name == "paper":
        if agents != 4:
            raise ParameterError(f"`agents` must be 4 for the paper topology; got {agents}.")
        t = paper_topology(pinning)
        return Topology(t.adjacency, 0.0, directed, "paper").with_leaders(
            (0,) if leaders is None else leaders, pinning)
    if name in BUILTIN:
        # The scenario check and the diagram build ask for the same graph: one object
        # (topologies are read-only), the last few kept.
        key = (name, agents, tuple(map(str, (0,) if leaders is None else leaders)),
               float(pinning), bool(directed))
        if key not in _BUILT:
            if len(_BUILT) >= 4:
                _BUILT.pop(next(iter(_BUILT)))
            _BUILT[key] = BUILTIN[name](agents, (0,) if leaders is None else leaders,
                                        pinning, directed=directed)
        return _BUILT[key]
    if Path(name).suffix.lower() in (".csv", ".json", ".graphml"):
        return load_topology(name, leaders, pinning, directed)
    choices = ["paper", *BUILTIN]
    raise ParameterError(f"`topology` must be one of {choices} or a .csv/.json/.graphml file; "
                         f"got {name!r}{did_you_mean(name, choices)}.")


# -- files -------------------------------------------------------------------------------------
def load_topology(path: str | Path, leaders: Sequence[Any] | None = None, pinning: float = 1.0,
                  directed: bool = False) -> Topology:
    """Read a topology file; nodes keep the file's order.

    ``.csv``
        Read with the csv module: UTF-8 with or without a byte-order mark, any line
        ending, quoted cells, the separator sniffed (``,``, ``;``, tab, else spaces),
        ``#`` starts a comment. Either the N x N adjacency (``a_ij != 0`` when i takes
        information from j) with an optional header row of node ids (and then
        optionally the same id first on every row), or an edge list: a header
        ``source,target[,weight]`` (or ``from,to``) and one edge per row, nodes in the
        order they first appear; information flows from source to target (the target
        hears the source), and without ``directed`` both ways.
    ``.json``
        A bare N x N list, or ``{"adjacency": [[...]], "ids": [...], "labels": [...], "leaders":
        [...], "pinning": [...] or b, "directed": bool}`` (only ``adjacency``
        required), or ``{"nodes": [...], "edges": [...], "directed": bool}`` with
        nodes ``"id"`` or ``{"id", "label", "leader", "pinning"}`` and edges
        ``[source, target(, weight)]`` or ``{"source", "target", "weight"}``
        (``links`` is accepted for ``edges``); networkx's node-link format
        (``nx.node_link_data``: node objects with ``id``, link objects) is read by
        networkx itself. Without a node list the nodes are the edges' ids in natural order
        (``n2`` before ``n10``). In a directed graph information flows from source to
        target.
    ``.graphml``
        Read by networkx: node ids, a ``label``, a ``leader`` (bool) and a ``pinning``
        node attribute, a ``weight`` edge attribute; a directed file makes a
        directed topology.

    Explicit ``leaders`` (ids or indices) replace the file's leaders, all pinned with
    ``pinning``; without them the file's leaders are used, else agent 0.

    Raises
    ------
    ParameterError
        One line naming the file, the row or key, and what was expected.
    """
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"`topology` file {str(path)!r} does not exist.")
    suffix = path.suffix.lower()
    readers = {".csv": _read_csv, ".json": _read_json, ".graphml": _read_graphml}
    if suffix not in readers:
        raise ParameterError(f"`topology` file must be .csv, .json or .graphml; got "
                             f"{str(path)!r}.")
    try:
        topo = readers[suffix](path, pinning, directed)
        if leaders is not None:
            topo = topo.with_leaders(leaders, pinning)
        elif not topo.leaders:
            topo = topo.with_leaders([0], pinning)
    except ParameterError as exc:
        msg = str(exc)
        raise ParameterError(msg if msg.startswith("topology file") else
                             f"topology file {str(path)!r}: {msg}") from None
    return topo


def _fail(path: Path, where: str, what: str) -> ParameterError:
    return ParameterError(f"topology file {str(path)!r}, {where}: {what}")


def _number(path: Path, where: str, v: Any) -> float:
    try:
        x = float("nan" if isinstance(v, bool) else v)
    except (TypeError, ValueError):
        x = None
    if x is None or isinstance(v, bool):
        raise _fail(path, where, f"expected a number; got {v!r}.")
    if not np.isfinite(x) or x < 0 or x > MAX_WEIGHT:
        raise _fail(path, where, f"expected a finite number in [0, {MAX_WEIGHT:g}]; got {v!r}.")
    return x


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


#: Header cells that mark an edge-list CSV (lower case): source, target and weight columns.
_EDGE_HEADERS = {("source", "target"), ("from", "to"), ("src", "dst")}


def _csv_rows(path: Path) -> list[tuple[int, list[str]]]:
    """The file's non-empty rows as (line number, cells): UTF-8 with or without a BOM,
    any line ending, ``#`` comments, quotes; the separator sniffed among ``,``, ``;``
    and tab, else runs of spaces."""
    import csv

    try:
        text = path.read_bytes().decode("utf-8-sig")  # a spreadsheet's BOM goes
    except UnicodeDecodeError:
        raise _fail(path, "line 1", "expected UTF-8 text (a CSV adjacency matrix or edge "
                                    "list).") from None
    lines = [(k + 1, ln.split("#", 1)[0].strip()) for k, ln in enumerate(text.splitlines())]
    lines = [(k, ln) for k, ln in lines if ln]
    if not lines:
        raise _fail(path, "line 1", "expected an N x N adjacency matrix or an edge list; the "
                                    "file is empty.")
    sample = "\n".join(ln for _, ln in lines[:50])
    try:
        sep = csv.Sniffer().sniff(sample, delimiters=",;\t").delimiter
    except csv.Error:  # one column, or only spaces between the values
        sep = next((c for c in ";,\t" if c in sample), " ")
    reader = csv.reader([ln if sep != " " else " ".join(ln.split()) for _, ln in lines],
                        delimiter=sep, skipinitialspace=True)
    return [(k, [c.strip() for c in cells]) for (k, _), cells in zip(lines, reader, strict=True)]


def _read_csv(path: Path, pinning: float, directed: bool) -> Topology:
    rows = _csv_rows(path)
    k0, first = rows[0]
    if tuple(c.lower() for c in first[:2]) in _EDGE_HEADERS:
        return _csv_edges(path, rows, pinning, directed)
    ids = None
    if not all(_is_number(c) for c in first if c):
        ids = [c for c in first if c] if first and first[0] else [c for c in first[1:]]
        rows = rows[1:]
    n = len(ids) if ids is not None else len(rows[0][1]) if rows else 0
    A = np.zeros((n, n))
    if len(rows) != n:
        per = ", one per id of the header" if ids else ""
        hint = " (for an edge list, start the file with the header row source,target" \
            "[,weight])" if n in (2, 3) else ""
        raise _fail(path, f"line {rows[-1][0] if rows else k0}",
                    f"expected {n} rows of weights (a square N x N adjacency{per}); got "
                    f"{len(rows)}{hint}.")
    for r, (k, cells) in enumerate(rows):
        if len(cells) == n + 1 and not _is_number(cells[0]):
            if ids is not None and cells[0] != ids[r]:
                raise _fail(path, f"line {k}", f"expected row label {ids[r]!r} (the header's "
                                               f"order); got {cells[0]!r}.")
            cells = cells[1:]
        if len(cells) != n:
            raise _fail(path, f"line {k}", f"expected {n} values (a square N x N adjacency); "
                                           f"got {len(cells)}.")
        for c, v in enumerate(cells):
            if n in (2, 3) and not _is_number(v):  # most likely an edge list without header
                raise _fail(path, f"line {k}, column {c + 1}",
                            f"expected a number; got {v!r} (for an edge list, start the file "
                            f"with the header row source,target[,weight]).")
            A[r, c] = _number(path, f"line {k}, column {c + 1}", v)
    return Topology(A, 0.0, directed, path.stem, ids)


def _csv_edges(path: Path, rows: list, pinning: float, directed: bool) -> Topology:
    """An edge list: a header ``source,target[,weight]`` (or from,to), one edge per row;
    the nodes in the order they first appear. Information flows source -> target (the
    target hears the source); without ``directed`` every edge also runs back."""
    header = [c.lower() for c in rows[0][1]]
    if len(header) > 3 or (len(header) == 3 and header[2] != "weight"):
        raise _fail(path, f"line {rows[0][0]}", f"expected the edge-list header source,target"
                                                f"[,weight]; got {','.join(rows[0][1])!r}.")
    index: dict[str, int] = {}
    edges = []
    for k, cells in rows[1:]:
        if len(cells) not in (2, len(header)) or not cells[0] or not cells[1]:
            raise _fail(path, f"line {k}", f"expected {','.join(header)} (an edge); got "
                                           f"{','.join(cells)!r}.")
        s, t = cells[0], cells[1]
        if s == t:
            raise _fail(path, f"line {k}", f"expected two different nodes; got a self-loop on "
                                           f"{s!r}.")
        w = _number(path, f"line {k}, column 3", cells[2]) if len(cells) == 3 else 1.0
        for v in (s, t):
            index.setdefault(v, len(index))
        edges.append((index[s], index[t], w))
    if not edges:
        raise _fail(path, f"line {rows[0][0]}", "expected at least one edge below the header.")
    A = np.zeros((len(index), len(index)))
    for s, t, w in edges:
        A[t, s] = w  # the target takes information from the source
        if not directed:
            A[s, t] = w
    return Topology(A, 0.0, directed, path.stem, list(index))


def _keys(path: Path, where: str, d: Any, allowed: set[str], required: set[str]) -> dict:
    if not isinstance(d, dict):
        raise _fail(path, where, f"expected an object with keys {sorted(allowed)}; got "
                                 f"{type(d).__name__}.")
    from hycosim.automaton.exceptions import did_you_mean

    for k in d:
        if k not in allowed:
            raise _fail(path, f"{where} key {k!r}", f"unknown key{did_you_mean(k, allowed)}; "
                                                     f"allowed: {', '.join(sorted(allowed))}.")
    for k in required - set(d):
        raise _fail(path, where, f"expected key {k!r}.")
    return d


def _read_json(path: Path, pinning: float, directed: bool) -> Topology:
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise _fail(path, f"line {getattr(exc, 'lineno', 1)}",
                    f"expected JSON; {getattr(exc, 'msg', exc)}.") from None
    if isinstance(data, list):  # a bare N x N matrix
        data = {"adjacency": data}
    if isinstance(data, dict) and isinstance(data.get("links"), list) \
            and isinstance(data.get("nodes"), list) \
            and all(isinstance(v, dict) and "id" in v for v in data["nodes"]) \
            and all(isinstance(e, dict) for e in data["links"]):
        return _node_link(path, data, pinning, directed)
    top = {"adjacency", "ids", "labels", "leaders", "pinning", "directed", "name", "nodes",
           "edges", "links"}
    data = _keys(path, "top level", data, top, set())
    if "directed" in data:
        if not isinstance(data["directed"], bool):
            raise _fail(path, "key 'directed'", f"expected true or false; got "
                                                f"{data['directed']!r}.")
        directed = directed or data["directed"]
    name = str(data.get("name", path.stem))
    if "adjacency" in data:
        return _json_matrix(path, data, pinning, directed, name)
    if "edges" in data or "links" in data:
        return _json_edges(path, data, pinning, directed, name)
    raise _fail(path, "top level", "expected key 'adjacency' (an N x N matrix) or 'edges' (a "
                                   "list of [source, target, weight]).")


def _node_link(path: Path, data: dict, pinning: float, directed: bool) -> Topology:
    """networkx's node-link JSON (``nx.node_link_data``: ``nodes``, ``links``, ``directed``,
    ``multigraph``, ``graph``), read by networkx; a link source -> target means the target
    hears the source; ``leader``/``pinning``/``label`` node attributes as in GraphML."""
    import networkx as nx

    try:
        # both spellings of the links' key: networkx < 3.4 reads "links", later "edges"
        g = nx.node_link_graph({**data, "edges": data["links"]})
    except (KeyError, TypeError, ValueError, nx.NetworkXError) as exc:
        raise _fail(path, "node-link", f"expected networkx node-link data; {exc!r:.120}.") \
            from None
    for s, t, d in g.edges(data=True):
        if s == t:
            raise _fail(path, f"link {s!r} -> {t!r}", "expected two different nodes; got a "
                                                      "self-loop.")
        _number(path, f"link {s!r} -> {t!r} weight", d.get("weight", 1.0))
    if g.is_multigraph():
        g = nx.DiGraph(g) if g.is_directed() else nx.Graph(g)
    if directed and not g.is_directed():
        g = g.to_directed()
    name = str(data.get("graph", {}).get("name") or path.stem) \
        if isinstance(data.get("graph"), dict) else path.stem
    return Topology.from_networkx(g, None, pinning, name=name,
                                  directed=directed or g.is_directed())


def _str_list(path: Path, key: str, v: Any, n: int) -> list[str]:
    if not isinstance(v, list) or len(v) != n or not all(isinstance(s, (str, int)) for s in v):
        raise _fail(path, f"key {key!r}", f"expected a list of {n} names; got {v!r:.80}.")
    return [str(s) for s in v]


def _json_matrix(path: Path, data: dict, pinning: float, directed: bool, name: str) -> Topology:
    rows = data["adjacency"]
    if not isinstance(rows, list) or not rows:
        raise _fail(path, "key 'adjacency'", "expected a non-empty list of rows.")
    n = len(rows)
    A = np.zeros((n, n))
    for r, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != n:
            got = f"{len(row)} values" if isinstance(row, list) else repr(row)
            raise _fail(path, f"key 'adjacency' row {r}", f"expected {n} numbers (a square "
                                                          f"N x N matrix); got {got}.")
        for c, v in enumerate(row):
            A[r, c] = _number(path, f"key 'adjacency' row {r}, column {c}", v)
    ids = _str_list(path, "ids", data["ids"], n) if "ids" in data else None
    labels = _str_list(path, "labels", data["labels"], n) if "labels" in data else None
    topo = Topology(A, 0.0, directed, name, ids, labels)
    return _json_leaders(path, data, topo, pinning)


def _json_leaders(path: Path, data: dict, topo: Topology, pinning: float) -> Topology:
    n = topo.n
    if "pinning" in data:
        p = data["pinning"]
        if isinstance(p, list):
            if len(p) != n:
                raise _fail(path, "key 'pinning'", f"expected {n} gains (one per node); got "
                                                   f"{len(p)}.")
            b = np.array([_number(path, f"key 'pinning' item {k}", v) for k, v in enumerate(p)])
            if "leaders" not in data:
                return Topology(topo.adjacency, b, topo.directed, topo.name, topo.ids,
                                topo.labels)
        else:
            pinning = _number(path, "key 'pinning'", p)
    if "leaders" in data:
        ld = data["leaders"]
        if not isinstance(ld, list):
            raise _fail(path, "key 'leaders'", f"expected a list of node ids or indices; got "
                                               f"{ld!r}.")
        try:
            return topo.with_leaders(ld, pinning)
        except ParameterError as exc:
            raise _fail(path, "key 'leaders'", str(exc).removeprefix("`leaders`: ")) from None
    return topo


def _json_edges(path: Path, data: dict, pinning: float, directed: bool, name: str) -> Topology:
    edges = data.get("edges", data.get("links"))
    ekey = "edges" if "edges" in data else "links"
    if not isinstance(edges, list):
        raise _fail(path, f"key {ekey!r}", "expected a list of edges.")
    parsed = []
    for k, e in enumerate(edges):
        where = f"key {ekey!r} item {k}"
        if isinstance(e, dict):
            e = _keys(path, where, e, {"source", "target", "weight"}, {"source", "target"})
            s, t, w = e["source"], e["target"], e.get("weight", 1.0)
        elif isinstance(e, list) and len(e) in (2, 3):
            s, t, w = e[0], e[1], (e[2] if len(e) == 3 else 1.0)
        else:
            raise _fail(path, where, f"expected [source, target] or [source, target, weight] "
                                     f"or an object; got {e!r}.")
        parsed.append((str(s), str(t), _number(path, f"{where} weight", w)))
    nodes, labels, flags = [], [], []
    if "nodes" in data:
        if not isinstance(data["nodes"], list):
            raise _fail(path, "key 'nodes'", "expected a list of node ids or objects.")
        for k, v in enumerate(data["nodes"]):
            if isinstance(v, dict):
                v = _keys(path, f"key 'nodes' item {k}", v, {"id", "label", "leader", "pinning"},
                          {"id"})
                nodes.append(str(v["id"]))
                labels.append(str(v.get("label", v["id"])))
                b = _number(path, f"key 'nodes' item {k} pinning", v.get("pinning", pinning))
                flags.append(b if _truthy(v.get("leader", False)) else 0.0)
            elif isinstance(v, (str, int)) and not isinstance(v, bool):
                nodes.append(str(v))
                labels.append(str(v))
                flags.append(0.0)
            else:
                raise _fail(path, f"key 'nodes' item {k}", f"expected a node id or an object "
                                                           f"with 'id'; got {v!r}.")
        if len(set(nodes)) != len(nodes):
            raise _fail(path, "key 'nodes'", "expected distinct node ids.")
    else:
        nodes = sorted({x for s, t, _ in parsed for x in (s, t)}, key=natural_key)
        labels, flags = list(nodes), [0.0] * len(nodes)
    index = {v: k for k, v in enumerate(nodes)}
    n = len(nodes)
    if n == 0:
        raise _fail(path, f"key {ekey!r}", "expected at least one node.")
    A = np.zeros((n, n))
    for k, (s, t, w) in enumerate(parsed):
        for v in (s, t):
            if v not in index:
                raise _fail(path, f"key {ekey!r} item {k}", f"node {v!r} is not in 'nodes'.")
        if s == t:
            raise _fail(path, f"key {ekey!r} item {k}", f"expected two different nodes; got a "
                                                       f"self-loop on {s!r}.")
        A[index[t], index[s]] = w  # information flows source -> target: target hears source
        if not directed:
            A[index[s], index[t]] = w
    topo = Topology(A, np.array(flags), directed, name, nodes, labels)
    return _json_leaders(path, data, topo, pinning)


def _read_graphml(path: Path, pinning: float, directed: bool) -> Topology:
    import xml.etree.ElementTree as ET

    import networkx as nx

    try:
        g = nx.read_graphml(path)
    except (ET.ParseError, nx.NetworkXError, KeyError, ValueError, TypeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise _fail(path, "GraphML", f"expected a GraphML document; {first}.") from None
    if g.number_of_nodes() == 0:
        raise _fail(path, "GraphML", "expected at least one <node>.")
    for s, t, d in g.edges(data=True):
        if s == t:
            raise _fail(path, f"edge {s!r} -> {t!r}", "expected two different nodes; got a "
                                                      "self-loop.")
        _number(path, f"edge {s!r} -> {t!r} attribute 'weight'", d.get("weight", 1.0))
    for v, d in g.nodes(data=True):
        if "pinning" in d:
            _number(path, f"node {v!r} attribute 'pinning'", d["pinning"])
    if g.is_multigraph():
        g = nx.DiGraph(g) if g.is_directed() else nx.Graph(g)
    if directed and not g.is_directed():
        g = g.to_directed()
    return Topology.from_networkx(g, None, pinning, name=path.stem,
                                  directed=directed or g.is_directed())


# -- sensing range and the log of a run ------------------------------------------------------
def sensing_topology(base: Topology, positions: np.ndarray, sensing_range: float) -> Topology:
    """The topology at one instant (Definition 1): the edges of ``base`` whose
    two agents are within ``sensing_range`` of each other."""
    pos = np.asarray(positions, dtype=float)
    if pos.shape != (base.n, 3):
        raise ShapeError(f"`positions` must have shape ({base.n}, 3); got {pos.shape}.")
    # only the base graph's edges can be in range: O(E), not the N x N distances
    d = np.linalg.norm(pos[base._rows] - pos[base._cols], axis=-1)
    return base._subgraph(d <= sensing_range)


@dataclass
class TopologyLog:
    """The set of topologies a run went through, with when each first and
    last held, and the agents isolated in each."""

    entries: dict[frozenset, dict] = field(default_factory=dict)
    sequence: list[tuple[float, frozenset]] = field(default_factory=list)

    def record(self, t: float, topo: Topology) -> None:
        key = topo.edge_set()
        if not self.sequence or self.sequence[-1][1] != key:
            self.sequence.append((t, key))
        if key not in self.entries:
            self.entries[key] = {"first_t": t, "topology": topo, "isolated": topo.isolated(),
                                 "condition_holds": topo.condition_holds()}
        self.entries[key]["last_t"] = t

    @property
    def topologies(self) -> list[Topology]:
        return [e["topology"] for e in self.entries.values()]

    def summary(self) -> list[dict]:
        return [{"edges": sorted([list(p) for p in k]), "first_t": e["first_t"],
                 "last_t": e["last_t"], "isolated": e["isolated"],
                 "condition_holds": e["condition_holds"]} for k, e in self.entries.items()]
