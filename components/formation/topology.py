"""The formation topology (D7): :class:`Topology`, the matrices of eq. (21), Assumption 4,
sensing range (Definition 1), isolated agents (Definition 4). The built-in graphs are
in :mod:`.graph`, the file formats in :mod:`.topology_files`.

Convention: ``adjacency[i, j] = a_ij != 0`` when agent *i* takes information
from agent *j* (information flows along the networkx edge ``j -> i`` of a
directed graph); ``pinning[i] = b_i > 0`` marks a leader (Definition 2), which
sees the reference. Agents are indexed 0..N-1 in the order of the file (or of
the ids' natural order, see :func:`load_topology`); each also has an ``id``
(the file's node name, default its index) and a ``label``.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from hycosim.automaton.exceptions import ParameterError, ShapeError
from hycosim.automaton.validate import positive_float, positive_int

if TYPE_CHECKING:  # networkx is imported where a function needs it (start-up time)
    import networkx as nx

__all__ = ["MAX_WEIGHT", "Topology", "natural_key"]


def _unique(a: np.ndarray) -> np.ndarray:
    """The sorted distinct entries of the integer array ``a`` (``np.unique(a)``, which
    imports ``numpy.ma`` on its first call: 9 ms of every run's start)."""
    a = np.sort(a)
    return a[np.concatenate(([True], a[1:] != a[:-1]))] if a.size else a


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
        key = _unique(lo * self.n + hi)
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
                nxt = _unique(nxt[~reached[nxt]])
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
