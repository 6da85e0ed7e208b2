"""Stability analysis over topologies read from files: gain maps, mode tables and settling
bounds against the matrix exponential."""

from __future__ import annotations

import json

import networkx as nx
import numpy as np
import pytest
from hycosim.automaton import ParameterError
from hycosim.components.formation.graph import Topology, build_topology, load_topology
from hycosim.components.formation.stability import (
    a_hs,
    analyze,
    gain_map,
    mode_table,
)
from hypothesis import given, settings
from hypothesis import strategies as st


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt
    plt.close("all")


def test_ring_of_twelve_keeps_file_order_and_leader_by_id(tmp_path):
    g = nx.cycle_graph([f"n{i}" for i in range(12)])
    nx.write_graphml(g, tmp_path / "ring12.graphml")
    t = build_topology(str(tmp_path / "ring12.graphml"), leaders=["10"])
    assert t.leader_ids == ["n10"]  # index 10 is n10 (the file's order, not n8 alphabetically)
    assert build_topology(str(tmp_path / "ring12.graphml"), leaders=["n2"]).leaders == [2]
    with pytest.raises(ParameterError, match=r"'uav9' is neither a node id of topology "
                                             r"'ring12' \(ids: n0, n1"):
        t.with_leaders(["uav9"])


def test_json_edge_list_in_natural_order_and_matrix_form(tmp_path):
    edges = {"edges": [["n10", "n2", 2.0], {"source": "n2", "target": "n1"}],
             "leaders": ["n1"]}
    (tmp_path / "e.json").write_text(json.dumps(edges))
    t = load_topology(tmp_path / "e.json")
    assert t.ids == ("n1", "n2", "n10") and t.leader_ids == ["n1"]
    assert t.adjacency[1, 2] == 2.0 and t.adjacency[0, 1] == 1.0
    nodes = {"nodes": [{"id": "b", "leader": True, "pinning": 3.0}, "a"],
             "edges": [["a", "b"]], "directed": True}
    (tmp_path / "d.json").write_text(json.dumps(nodes))
    t = load_topology(tmp_path / "d.json")
    # Directed: information flows source -> target, so b hears a (a_ba = 1).
    assert t.ids == ("b", "a") and t.directed and t.adjacency[0, 1] == 1.0
    assert t.adjacency[1, 0] == 0.0 and t.pinning.tolist() == [3.0, 0.0]
    (tmp_path / "m.json").write_text("[[0, 1], [1, 0]]")  # a bare matrix
    assert load_topology(tmp_path / "m.json").leaders == [0]


@pytest.mark.parametrize("text", [
    "a,b,c\n0,1,1\n1,0,1\n1,1,0\n",           # header row
    "0;1;1\n1;0;1\n1;1;0\n",                  # semicolons
    "0 1 1\n1 0 1\n1 1 0\n",                  # whitespace
    ",a,b,c\na,0,1,1\nb,1,0,1\nc,1,1,0\n",    # header and row labels
    "# a comment\n0, 1, 1\n\n1, 0, 1\n1, 1, 0\n"])
def test_csv_variants_read_the_same_matrix(tmp_path, text):
    (tmp_path / "t.csv").write_text(text)
    t = load_topology(tmp_path / "t.csv")
    assert np.array_equal(t.adjacency, np.ones((3, 3)) - np.eye(3))
    assert t.ids == (("a", "b", "c") if "a" in text and "comment" not in text else
                     ("0", "1", "2"))


# -- gain map, poles and modes ---------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(st.integers(3, 7), st.integers(0, 10_000))
def test_gain_map_boundary_agrees_with_hurwitz_test_on_a_grid(n, seed):
    rng = np.random.default_rng(seed)
    A = (rng.random((n, n)) < 0.4) * rng.uniform(0.2, 2.0, (n, n))
    np.fill_diagonal(A, 0.0)
    A[np.arange(1, n), np.arange(n - 1)] = 1.0  # a chain from the leader reaches everyone
    A[0, n - 1] = rng.uniform(0.5, 2.0)           # and a cycle back, so mu can be complex
    t = Topology.from_adjacency(A, [0], directed=True)
    k1 = np.linspace(0.2, 3.0, 8)
    k2 = np.linspace(0.05, 4.0, 9)
    gm = gain_map(t.spectrum(), k1, k2)
    b = gm["bound"]
    for j, a in enumerate(k1):
        for i, c in enumerate(k2):
            if abs(c ** 2 / a - b) < 1e-3 * max(1.0, b):
                continue  # on the boundary itself the poles sit on the axis
            dense = np.max(np.linalg.eigvals(a_hs(t.G, a, c)).real) < -1e-9
            assert (c ** 2 / a > b) == dense == (gm["max_real"][i, j] < -1e-9)


def test_mode_table_multiplicity_and_overdamped():
    rows = mode_table(np.array([1.0, 1.0, 4.0]), 1.0, 3.0)
    # Overdamped, so the larger mu is the slower mode: mu = 4 gives s^2 + 12 s + 4,
    # slow pole -(12 - sqrt 128)/2 = -0.343; mu = 1 gives s^2 + 3 s + 1, -(3 - sqrt 5)/2.
    assert [r["mu"][0] for r in rows] == [4.0, 1.0]
    assert [r["multiplicity"] for r in rows] == [1, 2]
    assert rows[0]["decay_rate"] == pytest.approx((12 - np.sqrt(128)) / 2)
    assert rows[1]["decay_rate"] == pytest.approx((3 - np.sqrt(5)) / 2)
    assert rows[1]["damping_ratio"] == pytest.approx(1.5)  # k2 sqrt(mu/k1) / 2
    assert rows[0]["damping_ratio"] == pytest.approx(3.0)


# -- settling from the matrix exponential (non-normal A_HS) -----------------------------------
def _chain(tmp_path):
    """A -> B -> C -> D, leader A: G is a Jordan block, A_HS has an 8-fold eigenvalue -1."""
    p = tmp_path / "chain.json"
    p.write_text(json.dumps({"nodes": [{"id": "A", "leader": True}, "B", "C", "D"],
                             "edges": [["A", "B"], ["B", "C"], ["C", "D"]], "directed": True}))
    return p


def _fine_grid_settling(A, dt=1e-3, t_end=12.0):
    """The last sample of a fine grid where ||e^(A t)||_2 > 0.02 (an independent march)."""
    import scipy.linalg as sl

    E = sl.expm(A * dt)
    M = np.empty((int(round(t_end / dt)) + 1, *A.shape))
    M[0] = np.eye(A.shape[0])
    for k in range(1, len(M)):
        M[k] = M[k - 1] @ E
    above = np.nonzero(np.linalg.norm(M, 2, axis=(1, 2)) > 0.02)[0]
    assert above[-1] < len(M) - 1  # the grid reaches past the crossing
    return above[-1] * dt


def test_the_directed_chain_settles_as_the_matrix_exponential_says(tmp_path):
    from hycosim.components.formation.graph import load_topology
    from hycosim.components.formation.stability import a_hs

    topo = load_topology(_chain(tmp_path))
    assert topo.leader_ids == ["A"] and topo.directed
    res = analyze(topo, 1.0, 2.0)
    fine = _fine_grid_settling(a_hs(topo.G, 1.0, 2.0))
    st = res.settling
    assert st["method"] == "matrix exponential"
    assert fine <= st["time_s"] <= fine + 1e-3  # within one sample of the fine grid
    assert st["time_s"] == pytest.approx(10.37, abs=0.01)  # not the 4 s of 4 / sigma
    assert st["eigen_estimate_s"] == pytest.approx(np.log(50.0))
    assert st["peak_gain"] > 1.0 and st["time_s"] <= st["bound_s"]  # the Lyapunov bound holds


def test_an_undirected_graph_settles_close_to_its_eigenvalue_estimate():
    from hycosim.components.formation.stability import a_hs

    res = analyze(build_topology("paper"), 1.0, 2.0)
    fine = _fine_grid_settling(a_hs(res.topology.G, 1.0, 2.0), dt=4e-3, t_end=60.0)
    assert fine <= res.settling["time_s"] <= fine + 4e-3


def test_the_settling_bound_above_the_expm_limit_is_a_bound():
    from hycosim.components.formation.stability import EXPM_LIMIT, settling_time

    res = analyze(build_topology("line", EXPM_LIMIT + 1), 1.0, 2.0)
    st = res.settling
    assert st["method"] == "Lyapunov bound" and st["time_s"] is None
    exact = settling_time(res.A, res.P)
    assert exact["time_s"] <= st["bound_s"]
