"""The consensus law and estimator: the formation error, convergence at the A_hs rate, and
the follower's estimate of the leader's acceleration."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import Constant, Diagram, simulate
from hycosim.components.formation.consensus import ConsensusLaw, formation_error
from hycosim.components.formation.graph import (
    paper_topology,
)


def test_formation_error_is_eq_30():
    topo = paper_topology()
    rng = np.random.default_rng(0)
    p, v, d = rng.normal(size=(4, 3)), rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    r, dr = rng.normal(size=3), rng.normal(size=3)
    Z = formation_error(topo, p, v, d, r, dr)
    # eq. (30): (G kron I) (x - delta) - (G^L kron I)(1 kron R)
    ref = (np.kron(topo.G, np.eye(3)) @ (p - d).ravel()
           - np.kron(topo.GL, np.eye(3)) @ np.tile(r, 4))
    assert np.allclose(Z[:, :3].ravel(), ref)
    # Pairwise form, eq. (27): sum_j a_ij Z_ij + b_i Z_io
    e = p - d
    for i in range(4):
        pair = sum(topo.adjacency[i, j] * (e[i] - e[j]) for j in range(4))
        assert np.allclose(Z[i, :3], pair + topo.pinning[i] * (e[i] - r))


def test_consensus_law_double_integrators_converge_at_a_hs_rate():
    """Point-mass agents under the law: the errors decay like exp(max Re eig(A_HS) t)."""
    from hycosim.automaton import ODEBlock

    topo = paper_topology()
    offsets = np.array([[0, 0, 0], [-1, 1, 0], [-1, -1, 0], [-2, 0, 0]], float)
    law = ConsensusLaw("law", topo, 1.0, 2.0, offsets)
    blocks = [law, Constant("ref", np.zeros(9))]
    rng = np.random.default_rng(1)
    for i in range(4):
        x0 = np.zeros(12)
        x0[:3] = offsets[i] + rng.normal(size=3)
        f = lambda t, x, u: np.concatenate([x[3:6], u["a"], np.zeros(6)])  # noqa: E731
        blocks.append(ODEBlock(f"agent{i}", f, x0, {"a": 3}, substeps=2))
    d = Diagram(blocks)
    d.connect("ref.out", "law.reference")
    for i in range(4):
        d.connect(f"agent{i}.y", f"law.state{i}")
        d.connect(f"law.accel{i}", f"agent{i}.a")
    tr = simulate(d, 0.01, 40.0)
    err = np.array([np.linalg.norm(tr[f"agent{i}.y"][:, :3] - offsets[i], axis=1)
                    for i in range(4)]).max(axis=0)
    assert err[-1] < 1e-2 * err[0]
    rate = -np.polyfit(tr.t[2000:], np.log(err[2000:]), 1)[0]
    assert rate == pytest.approx(0.1864, rel=0.05)


def test_follower_acceleration_estimate_tracks_the_leader():
    topo = paper_topology()
    law = ConsensusLaw("law", topo, 1.0, 2.0, estimator_gain=20.0)
    ref = np.zeros(9)
    ref[6:9] = [0.3, -0.2, 0.1]
    d = Diagram([law, Constant("ref", ref)])
    d.connect("ref.out", "law.reference")
    for i in range(4):
        d.set_input(f"law.state{i}", np.zeros(12))
    tr = simulate(d, 0.01, 5.0)
    for i in range(1, 4):
        assert np.allclose(tr[f"law.accel_estimate{i}"][-1], ref[6:9], atol=1e-6)
