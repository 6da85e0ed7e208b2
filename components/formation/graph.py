"""Formation topologies (D7): the built-in graphs (:data:`BUILTIN`, the paper's),
:func:`build_topology` by name or file, the topology at an instant within sensing range
(Definition 1) and the log of the topologies a run went through. The topology itself is
:class:`~.topology.Topology` (:mod:`.topology`), its files :mod:`.topology_files`;
both are re-exported here.

The conventions (who hears whom, leaders, ids) are :mod:`.topology`'s.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from hycosim.automaton.exceptions import ParameterError, ShapeError
from hycosim.automaton.validate import positive_int

from .topology import MAX_WEIGHT as MAX_WEIGHT
from .topology import Topology
from .topology import natural_key as natural_key
from .topology_files import load_topology as load_topology

# Topology, MAX_WEIGHT, natural_key (.topology) and load_topology (.topology_files) are
# re-exported: every import from graph keeps working.
__all__ = [
    "BUILTIN",
    "TopologyLog",
    "build_topology",
    "complete",
    "grid",
    "line",
    "paper_topology",
    "random_geometric",
    "ring",
    "sensing_topology",
    "star",
]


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
