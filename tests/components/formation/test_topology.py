"""Topologies: isolated agents and validation, and the sensing range changing the topology."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import ParameterError
from hycosim.components.formation.graph import (
    Topology,
    TopologyLog,
    build_topology,
    paper_topology,
    sensing_topology,
)


def test_isolated_agents_and_validation():
    A = np.zeros((3, 3))
    A[0, 1] = A[1, 0] = 1
    assert Topology.from_adjacency(A, [0]).isolated() == [2]
    with pytest.raises(ParameterError, match=r"must be symmetric for an undirected topology"):
        Topology.from_adjacency([[0, 1], [0, 0]], [0])
    with pytest.raises(ParameterError, match=r"`leaders` must be 0-based agent indices in "
                                             r"\[0, 1\] or node ids; got 5"):
        Topology.from_adjacency([[0, 1], [1, 0]], [5])
    with pytest.raises(ParameterError, match=r"`topology` must be one of .*did you mean 'ring'"):
        build_topology("rnig")


def test_sensing_range_changes_topology_and_log_is_right():
    base = paper_topology()
    log = TopologyLog()
    close = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    log.record(0.0, sensing_topology(base, close, 2.0))
    far = close.copy()
    far[2] = [10, 10, 0]  # agent 2 flies away: its edges 2-1 and 2-3 drop
    t1 = sensing_topology(base, far, 2.0)
    log.record(1.0, t1)
    log.record(2.0, sensing_topology(base, close, 2.0))
    assert t1.isolated() == [2] and t1.unreached() == [2]
    assert len(log.entries) == 2 and [t for t, _ in log.sequence] == [0.0, 1.0, 2.0]
    summary = log.summary()
    assert summary[0]["edges"] == sorted([list(p) for p in base.edge_set()])
    assert summary[1]["isolated"] == [2] and summary[1]["condition_holds"] is False
    assert summary[0]["first_t"] == 0.0 and summary[0]["last_t"] == 2.0
