"""Sparse topology checks equal the dense ones, up to a ring of 16384 agents."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import ParameterError
from hycosim.components.formation.graph import Topology, line, ring, sensing_topology
from hycosim.components.quadrotor.attitude import attitude_error_model
from hycosim.components.quadrotor.plant import QuadrotorParams

P = QuadrotorParams()
A, B = attitude_error_model(P.inertia, 0.01)


def test_sparse_topology_checks_equal_the_dense_ones():
    n = 12
    dense = Topology.from_adjacency(ring(n).adjacency, (0, 5))
    sparse = ring(n, (0, 5))
    assert "A" not in sparse._cache  # built from its edges: no N x N matrix
    assert sparse.edge_set() == dense.edge_set() and sparse.n_edges() == dense.n_edges() == n
    np.testing.assert_array_equal(sparse.G, dense.G)
    assert sparse.unreached() == dense.unreached() == []
    I, J = sparse.edge_pairs()
    assert list(zip(I.tolist(), J.tolist(), strict=True)) == sorted(
        {(min(i, j), max(i, j)) for i, j in dense.edge_set()})
    A = np.zeros((5, 5))
    A[0, 1] = A[1, 0] = A[2, 3] = A[3, 2] = 1.0
    cut = Topology.from_adjacency(A, (0,))
    assert cut.unreached() == [2, 3, 4] and cut.isolated() == [4]
    with pytest.raises(ParameterError, match=r"no leader reaches agent\(s\) \[2, 3, 4\]"):
        cut.check()
    A[2, 4] = 1.0
    with pytest.raises(ParameterError, match=r"must be symmetric .* got a\[2, 4\] = 1 but "
                                             r"a\[4, 2\] = 0"):
        Topology.from_adjacency(A, (0,))
    directed = line(6, (0,), directed=True)  # information flows 0 -> 1 -> ... -> 5
    assert directed.unreached() == [] and line(6, (5,), directed=True).unreached() == [0, 1, 2,
                                                                                          3, 4]
    pos = np.c_[np.arange(n) * 1.0, np.zeros((n, 2))]
    pos[7:] += 10.0
    near = sensing_topology(sparse, pos, 1.5)
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    assert near.edge_set() == frozenset(
        zip(*np.nonzero(np.where(d <= 1.5, dense.adjacency, 0)), strict=True))


def test_a_ring_of_16384_agents_is_checked_without_a_dense_matrix():
    t = ring(16384, list(range(0, 16384, 16)))
    t.check()
    assert "A" not in t._cache and "G" not in t._cache
    assert t.n_edges() == 16384 and t.degree().max() == 2
