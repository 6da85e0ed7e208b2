"""Formation topologies (D7): networkx graphs, the matrices of eq. (21),
Assumption 4, sensing range (Definition 1) and isolated agents (Definition 4).

Convention: ``adjacency[i, j] = a_ij != 0`` when agent *i* takes information
from agent *j* (information flows along the networkx edge ``j -> i`` of a
directed graph); ``pinning[i] = b_i > 0`` marks a leader (Definition 2), which
sees the reference. Agents are 0-based.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import networkx as nx
import numpy as np

from automaton.exceptions import ParameterError, ShapeError
from automaton.validate import positive_float, positive_int

__all__ = ["Topology", "paper_topology", "ring", "line", "star", "complete", "grid",
           "random_geometric", "build_topology", "load_topology", "sensing_topology",
           "TopologyLog", "BUILTIN"]


@dataclass(frozen=True)
class Topology:
    """A weighted interaction graph with leaders (pinning gains)."""

    adjacency: np.ndarray
    pinning: np.ndarray
    directed: bool = False
    name: str = "custom"

    def __post_init__(self):
        A = np.array(self.adjacency, dtype=float)
        n = A.shape[0] if A.ndim == 2 else 0
        if A.ndim != 2 or A.shape != (n, n) or n < 1:
            raise ShapeError(f"`adjacency` must be a square (N, N) matrix; got shape {A.shape}.")
        b = np.broadcast_to(np.array(self.pinning, dtype=float), (n,)).copy()
        if np.any(A < 0) or np.any(b < 0) or not np.all(np.isfinite(A)):
            raise ParameterError("`adjacency` weights and `pinning` gains must be finite and "
                                 ">= 0.")
        if np.any(np.diag(A) != 0):
            raise ParameterError(f"`adjacency` must have a zero diagonal (no self-loops); got "
                                 f"diagonal {np.diag(A).tolist()}.")
        if not self.directed and not np.allclose(A, A.T):
            raise ParameterError("`adjacency` must be symmetric for an undirected topology "
                                 "(Assumption 3); pass directed=True for a directed one.")
        object.__setattr__(self, "adjacency", A)
        object.__setattr__(self, "pinning", b)

    # -- the matrices of eq. (21) -------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.adjacency.shape[0]

    @property
    def GA(self) -> np.ndarray:
        return self.adjacency

    @property
    def GD(self) -> np.ndarray:
        return np.diag(self.adjacency.sum(axis=1))

    @property
    def GL(self) -> np.ndarray:
        return np.diag(self.pinning)

    @property
    def G(self) -> np.ndarray:
        """G = G^D - G^A + G^L (eq. 21)."""
        return self.GD - self.GA + self.GL

    @property
    def leaders(self) -> list[int]:
        return np.flatnonzero(self.pinning > 0).tolist()

    def edge_set(self) -> frozenset[tuple[int, int]]:
        """Pairs ``(i, j)`` with ``a_ij != 0`` (i takes information from j)."""
        i, j = np.nonzero(self.adjacency)
        return frozenset(zip(i.tolist(), j.tolist()))

    def isolated(self) -> list[int]:
        """Agents with no neighbour (Definition 4)."""
        nz = self.adjacency != 0
        return np.flatnonzero(~nz.any(axis=1) & ~nz.any(axis=0)).tolist()

    def unreached(self) -> list[int]:
        """Agents to which no information path leads from any leader."""
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import breadth_first_order

        info = csr_matrix((self.adjacency != 0).T)  # j -> i when i takes from j
        reached = np.zeros(self.n, dtype=bool)
        for ld in self.leaders:
            if not reached[ld]:
                reached[breadth_first_order(info, ld, directed=True,
                                            return_predecessors=False)] = True
        return np.flatnonzero(~reached).tolist()

    def information_graph(self) -> nx.DiGraph:
        """DiGraph with an edge ``j -> i`` for each ``a_ij != 0`` (weight a_ij)."""
        g = nx.DiGraph()
        g.add_nodes_from(range(self.n))
        for i, j in self.edge_set():
            g.add_edge(j, i, weight=float(self.adjacency[i, j]))
        return g

    def to_networkx(self) -> nx.Graph:
        """Undirected: nx.Graph; directed: the information DiGraph. Nodes carry
        ``pinning`` and ``leader`` attributes."""
        g = self.information_graph() if self.directed else nx.Graph(self.information_graph())
        for i in range(self.n):
            g.nodes[i]["pinning"] = float(self.pinning[i])
            g.nodes[i]["leader"] = bool(self.pinning[i] > 0)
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
                                 f"(0-based); G is singular and Assumption 4 fails.")
        if not self.condition_holds():
            raise ParameterError(f"topology {self.name!r}: G does not satisfy Assumption 4 "
                                 f"(eigenvalues {np.round(np.linalg.eigvals(self.G), 6)}).")

    def condition_holds(self, tol: float = 1e-10) -> bool:
        """True when Assumption 4 holds.

        Up to 500 agents by the eigenvalues of G (smallest above ``tol``). Beyond,
        by the equivalent graph condition, O(N + edges): with non-negative weights
        G = L + diag(b) is positive definite (undirected) or has its spectrum in the
        open right half-plane (directed, a non-singular M-matrix) exactly when some
        leader reaches every agent.
        """
        if self.n > 500:
            return bool(self.leaders) and not self.unreached()
        if self.directed:
            return bool(np.min(np.linalg.eigvals(self.G).real) > tol)
        return bool(np.min(np.linalg.eigvalsh(self.G)) > tol)

    def with_adjacency(self, adjacency: np.ndarray, name: str | None = None) -> "Topology":
        return Topology(adjacency, self.pinning, self.directed, name or self.name)

    # -- constructors -------------------------------------------------------------------------
    @classmethod
    def from_networkx(cls, graph: nx.Graph, leaders: Sequence[int] = (0,), pinning: float = 1.0,
                      weight: str = "weight", name: str = "custom") -> "Topology":
        """From a networkx graph (nodes relabelled 0..N-1 in sorted order). A
        DiGraph edge ``j -> i`` means i takes information from j."""
        nodes = sorted(graph.nodes)
        A = nx.to_numpy_array(graph, nodelist=nodes, weight=weight).T if graph.is_directed() \
            else nx.to_numpy_array(graph, nodelist=nodes, weight=weight)
        return cls.from_adjacency(A, leaders, pinning, directed=graph.is_directed(), name=name)

    @classmethod
    def from_adjacency(cls, adjacency, leaders: Sequence[int] = (0,), pinning: float = 1.0,
                       directed: bool = False, name: str = "custom") -> "Topology":
        A = np.array(adjacency, dtype=float)
        n = A.shape[0] if A.ndim == 2 else 0
        b = np.zeros(n)
        for ld in leaders:
            if not (isinstance(ld, (int, np.integer)) and 0 <= ld < n):
                raise ParameterError(f"`leaders` must be 0-based agent indices in [0, {n - 1}]; "
                                     f"got {ld!r}.")
            b[ld] = positive_float("pinning", pinning)
        return cls(A, b, directed, name)


def paper_topology(pinning: float = 1.0) -> Topology:
    """The paper's 4-agent graph, eq. (22), agent 1 (index 0) the leader."""
    A = np.array([[0, 1, 0, 1], [1, 0, 1, 1], [0, 1, 0, 1], [1, 1, 1, 0]], dtype=float)
    return Topology.from_adjacency(A, (0,), pinning, name="paper")


def ring(n: int, leaders=(0,), pinning=1.0) -> Topology:
    return Topology.from_networkx(nx.cycle_graph(positive_int("agents", n)), leaders, pinning,
                                  name="ring")


def line(n: int, leaders=(0,), pinning=1.0) -> Topology:
    return Topology.from_networkx(nx.path_graph(positive_int("agents", n)), leaders, pinning,
                                  name="line")


def star(n: int, leaders=(0,), pinning=1.0) -> Topology:
    return Topology.from_networkx(nx.star_graph(positive_int("agents", n) - 1), leaders, pinning,
                                  name="star")


def complete(n: int, leaders=(0,), pinning=1.0) -> Topology:
    return Topology.from_networkx(nx.complete_graph(positive_int("agents", n)), leaders, pinning,
                                  name="complete")


def grid(n: int, leaders=(0,), pinning=1.0) -> Topology:
    """The most nearly square grid with ``n`` nodes (rows x cols = n)."""
    n = positive_int("agents", n)
    rows = max(r for r in range(1, int(np.sqrt(n)) + 1) if n % r == 0)
    g = nx.convert_node_labels_to_integers(nx.grid_2d_graph(rows, n // rows), ordering="sorted")
    return Topology.from_networkx(g, leaders, pinning, name="grid")


def random_geometric(n: int, leaders=(0,), pinning=1.0, radius: float = 0.5,
                     seed: int = 0) -> Topology:
    """A connected random geometric graph in the unit square (re-drawn with
    seed+1, seed+2, ... until connected, at most 100 draws)."""
    n = positive_int("agents", n)
    for k in range(100):
        g = nx.random_geometric_graph(n, radius, seed=seed + k)
        if nx.is_connected(g):
            return Topology.from_networkx(g, leaders, pinning, name="random")
    raise ParameterError(f"`radius` {radius} gives no connected random geometric graph of {n} "
                         f"agents in 100 draws; use a larger radius.")


BUILTIN = {"ring": ring, "line": line, "star": star, "complete": complete, "grid": grid,
           "random": random_geometric}


def build_topology(name: str, agents: int = 4, leaders: Sequence[int] = (0,),
                   pinning: float = 1.0, directed: bool = False) -> Topology:
    """A built-in topology by name (``paper`` or one of :data:`BUILTIN`), or a file."""
    from automaton.exceptions import did_you_mean

    if name == "paper":
        if agents != 4:
            raise ParameterError(f"`agents` must be 4 for the paper topology; got {agents}.")
        t = paper_topology(pinning)
        return Topology.from_adjacency(t.adjacency, leaders, pinning, directed, "paper")
    if name in BUILTIN:
        t = BUILTIN[name](agents, leaders, pinning)
        return Topology(t.adjacency, t.pinning, directed, name) if directed else t
    if Path(name).suffix.lower() in (".csv", ".json", ".graphml"):
        return load_topology(name, leaders, pinning, directed)
    choices = ["paper", *BUILTIN]
    raise ParameterError(f"`topology` must be one of {choices} or a .csv/.json/.graphml file; "
                         f"got {name!r}{did_you_mean(name, choices)}.")


def load_topology(path: str | Path, leaders: Sequence[int] = (0,), pinning: float = 1.0,
                  directed: bool = False) -> Topology:
    """Read a topology file.

    ``.csv``: the N x N adjacency (``a_ij != 0`` when i takes information from
    j), no header. ``.json``: ``{"adjacency": [[...]], "leaders": [...],
    "pinning": [...], "directed": bool}`` (only ``adjacency`` required; the
    file's leaders and pinning win over the arguments). ``.graphml``: read by
    networkx (a directed GraphML file makes a directed topology).
    """
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"`topology` file {str(path)!r} does not exist.")
    suffix = path.suffix.lower()
    name = path.stem
    if suffix == ".csv":
        with open(path, newline="") as fh:
            rows = [[float(v) for v in row] for row in csv.reader(fh) if row]
        return Topology.from_adjacency(rows, leaders, pinning, directed, name)
    if suffix == ".json":
        data = json.loads(path.read_text())
        if "adjacency" not in data:
            raise ParameterError(f"`topology` file {str(path)!r} has no 'adjacency' key.")
        directed = bool(data.get("directed", directed))
        if "pinning" in data:
            return Topology(data["adjacency"], data["pinning"], directed, name)
        return Topology.from_adjacency(data["adjacency"], data.get("leaders", leaders), pinning,
                                       directed, name)
    if suffix == ".graphml":
        g = nx.read_graphml(path)
        g = nx.convert_node_labels_to_integers(g, ordering="sorted")
        return Topology.from_networkx(g, leaders, pinning, name=name)
    raise ParameterError(f"`topology` file must be .csv, .json or .graphml; got {str(path)!r}.")


def sensing_topology(base: Topology, positions: np.ndarray, sensing_range: float) -> Topology:
    """The topology at one instant (Definition 1): the edges of ``base`` whose
    two agents are within ``sensing_range`` of each other."""
    pos = np.asarray(positions, dtype=float)
    if pos.shape != (base.n, 3):
        raise ShapeError(f"`positions` must have shape ({base.n}, 3); got {pos.shape}.")
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    return base.with_adjacency(np.where(d <= sensing_range, base.adjacency, 0.0))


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
        e = self.entries.get(key)
        if e is None:  # analysed once per distinct topology, not at every step
            e = self.entries[key] = {"first_t": t, "topology": topo,
                                     "isolated": topo.isolated(),
                                     "condition_holds": topo.condition_holds()}
        e["last_t"] = t

    @property
    def topologies(self) -> list[Topology]:
        return [e["topology"] for e in self.entries.values()]

    def summary(self) -> list[dict]:
        return [{"edges": sorted([list(p) for p in k]), "first_t": e["first_t"],
                 "last_t": e["last_t"], "isolated": e["isolated"],
                 "condition_holds": e["condition_holds"]} for k, e in self.entries.items()]

