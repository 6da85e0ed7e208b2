"""Topologies, Assumption 4, sensing range, formation error, consensus law,
stability of A_HS and the `hycosim stability` report."""

from __future__ import annotations

import json

import networkx as nx
import numpy as np
import pytest
from hycosim.automaton import Constant, Diagram, ParameterError, simulate
from hycosim.components.formation.consensus import ConsensusLaw, formation_error
from hycosim.components.formation.graph import (
    Topology,
    TopologyLog,
    build_topology,
    load_topology,
    paper_topology,
    sensing_topology,
)
from hycosim.components.formation.stability import (
    a_hs,
    analyze,
    common_lyapunov,
    gain_condition,
    sensing_subtopologies,
)
from hycosim.studies.cli import main as cli
from hypothesis import given, settings
from hypothesis import strategies as st


def test_paper_graph_eigenvalues_and_lyapunov():
    res = analyze(paper_topology(), 1.0, 2.0)
    assert np.allclose(res.eig_G.real, [0.1864, 2.4707, 4.0000, 4.3429], atol=5e-5)
    assert res.max_real_part == pytest.approx(-0.1864, abs=5e-5)
    assert res.hurwitz and res.G_condition_holds
    assert np.min(np.linalg.eigvalsh(res.P)) > 0 and res.residual < 1e-10
    # The decay-rate bound from P never exceeds the true rate.
    assert 0 < res.decay_rate_bound <= -res.max_real_part
    # In 3-D (kron I3) the spectrum is the same, each eigenvalue three times.
    res3 = analyze(paper_topology(), 1.0, 2.0, dim=3)
    key = lambda z: sorted(zip(np.round(z.real, 8), np.round(z.imag, 8), strict=True))  # noqa: E731
    assert key(res3.eig_A) == key(np.repeat(res.eig_A, 3))


def test_k2_zero_is_not_hurwitz(tmp_path):
    assert cli(["stability", "--k2", "0", "--out", str(tmp_path), "--json"]) == 0
    data = json.loads((tmp_path / "report.json").read_text())
    assert data["hurwitz"] is False and data["lyapunov"] is None
    assert abs(data["max_real_part"]) < 1e-9
    assert "NOT Hurwitz" in data["verdict"] and "imaginary axis" in data["verdict"]
    assert "NOT Hurwitz" in (tmp_path / "report.md").read_text()


def _connected_graphs():
    return st.integers(2, 7).flatmap(lambda n: st.tuples(
        st.just(n), st.integers(0, 10_000), st.floats(0.2, 3.0), st.floats(0.0, 3.0)))


@settings(max_examples=60, deadline=None)
@given(_connected_graphs())
def test_every_a_hs_eigenvalue_solves_the_quadratic(args):
    n, seed, k1, k2 = args
    g = nx.gnp_random_graph(n, 0.6, seed=seed)
    if not nx.is_connected(g):
        g = nx.path_graph(n)
    topo = Topology.from_networkx(g, leaders=[seed % n])
    mu = np.linalg.eigvals(topo.G)
    for s in np.linalg.eigvals(a_hs(topo.G, k1, k2)):
        resid = np.min(np.abs(s ** 2 + k2 * mu * s + k1 * mu))
        assert resid < 1e-8 * max(1.0, abs(s) ** 2)


@settings(max_examples=40, deadline=None)
@given(st.integers(3, 6), st.integers(0, 10_000), st.floats(0.1, 3.0), st.floats(0.1, 3.0))
def test_directed_gain_condition_matches_hurwitz(n, seed, k1, k2):
    rng = np.random.default_rng(seed)
    A = (rng.random((n, n)) < 0.5).astype(float) * rng.uniform(0.2, 2.0, (n, n))
    np.fill_diagonal(A, 0.0)
    A[np.arange(1, n), np.arange(n - 1)] = 1.0  # a directed chain from the leader reaches all
    topo = Topology.from_adjacency(A, [0], directed=True)
    holds, bound = gain_condition(topo.G, k1, k2)
    if abs(k2 ** 2 / k1 - bound) > 1e-6:
        assert holds == analyze(topo, k1, k2).hurwitz


def test_unreached_follower_and_leaderless_graph():
    A = np.array([[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]], float)
    topo = Topology.from_adjacency(A, [0], name="split")
    with pytest.raises(ParameterError, match=r"no leader reaches agent\(s\) \[2, 3\]"):
        topo.check()
    with pytest.raises(ParameterError, match=r"has no leader"):
        Topology(A, np.zeros(4), name="none").check()
    res = analyze(topo, 1.0, 2.0)
    assert not res.hurwitz and "No leader reaches agent(s) [2, 3]" in res.verdict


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


def test_builders_and_files(tmp_path):
    for name in ("ring", "line", "star", "complete", "grid", "random"):
        t = build_topology(name, 6, [0])
        assert t.n == 6 and t.condition_holds(), name
    A = paper_topology().adjacency
    np.savetxt(tmp_path / "g.csv", A, delimiter=",")
    (tmp_path / "g.json").write_text(json.dumps({"adjacency": A.tolist(), "leaders": [0]}))
    nx.write_graphml(paper_topology().to_networkx(), tmp_path / "g.graphml")
    for f in ("g.csv", "g.json", "g.graphml"):
        assert np.array_equal(load_topology(tmp_path / f, [0]).G, paper_topology().G), f
    with pytest.raises(ParameterError, match=r"does not exist"):
        load_topology(tmp_path / "missing.csv")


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


def test_common_lyapunov_over_sensing_topologies():
    subs = sensing_subtopologies(paper_topology())
    assert len(subs) == 14 and all(not t.unreached() for t in subs)
    res = common_lyapunov([analyze(t, 1.0, 2.0).A for t in subs])
    assert res["found"] and res["max_eig"] < 0
    P = res["P"]
    for t in subs:
        A = analyze(t, 1.0, 2.0).A
        assert np.max(np.linalg.eigvalsh(A.T @ P + P @ A)) < 0
    # An unstable member (k2 = 0 on every graph: purely imaginary poles) has none.
    none = common_lyapunov([a_hs(t.G, 1.0, 0.0) for t in subs[:3]])
    assert not none["found"] and "no common quadratic Lyapunov function" in none["statement"]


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


def test_stability_cli_writes_report_and_figures(tmp_path, capsys):
    assert cli(["stability", "--out", str(tmp_path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in ("agents", "leaders", "directed", "k1", "k2", "G", "eig_G", "G_condition_holds",
                "eig_A_HS", "hurwitz", "max_real_part", "lyapunov", "verdict"):
        assert key in data
    assert data["leaders"] == [0] and data["hurwitz"] is True
    assert set(data["lyapunov"]) >= {"P_min_eig", "P_max_eig", "residual"}
    for f in ("report.md", "report.json", "poles.png", "topology.png"):
        assert (tmp_path / f).stat().st_size > 0
    md = (tmp_path / "report.md").read_text()
    assert md.startswith("# Stability report") and "| A_HS Hurwitz | True |" in md
    assert cli(["stability", "--topology", "nope.csv", "--out", str(tmp_path)]) == 2
    import matplotlib.pyplot as plt
    assert plt.get_fignums() == []


# -- topology files as spreadsheets and graph tools write them --------------------------------
def _spreadsheet_csv(path):
    """What a spreadsheet saves as 'CSV UTF-8' in a ';' locale: BOM, quoted header, CRLF."""
    ids = ["uav1", "uav2", "uav3", "uav4"]
    A = [[0, 1, 0, 1], [1, 0, 1, 0], [0, 1, 0, 1], [1, 0, 1, 0]]
    rows = [";".join(f'"{i}"' for i in ["", *ids])] + \
        [";".join([f'"{ids[r]}"', *map(str, row)]) for r, row in enumerate(A)]
    path.write_bytes(b"\xef\xbb\xbf" + "\r\n".join(rows).encode() + b"\r\n")
    return path, np.array(A, float)


def test_a_spreadsheet_written_csv_loads_with_its_ids(tmp_path):
    from hycosim.components.formation.graph import load_topology

    path, A = _spreadsheet_csv(tmp_path / "sheet.csv")
    topo = load_topology(path, ["uav2"])
    assert list(topo.ids) == ["uav1", "uav2", "uav3", "uav4"] and topo.leader_ids == ["uav2"]
    np.testing.assert_array_equal(topo.adjacency, A)


def test_an_edge_list_csv_loads_in_the_order_of_first_appearance(tmp_path):
    from hycosim.components.formation.graph import load_topology

    path = tmp_path / "edges.csv"
    path.write_text('Source,Target,Weight\r\nuav1,uav2,1\r\n"uav2",uav3,2.5\r\nuav3,uav4,1\r\n')
    und = load_topology(path)
    assert list(und.ids) == ["uav1", "uav2", "uav3", "uav4"] and not und.directed
    assert und.adjacency[2, 1] == und.adjacency[1, 2] == 2.5
    di = load_topology(path, directed=True)
    # information flows source -> target: uav2 hears uav1, not the other way
    assert di.adjacency[1, 0] == 1.0 and di.adjacency[0, 1] == 0.0
    assert di.unreached() == [] and load_topology(path, ["uav4"], directed=True).unreached()


@pytest.mark.parametrize("text, match", [
    ("source,target,cost\na,b,1\n", r"line 1: expected the edge-list header "
                                    r"source,target\[,weight\]; got 'source,target,cost'"),
    ("from,to\na,a\n", r"line 2: expected two different nodes; got a self-loop on 'a'"),
    ("source;target\na;b;c;d\n", r"line 2: expected source,target \(an edge\); got 'a,b,c,d'"),
    ("source,target\n", r"line 1: expected at least one edge below the header"),
    ("from,to,weight\na,b,-1\n", r"line 2, column 3: expected a finite number in \[0, "),
    ("a,b\nx,y\nz,w\n", r"line 2, column 1: expected a number; got 'x' \(for an edge list, "
                        r"start the file with the header row source,target\[,weight\]\)"),
    ("a,b\nx,y\n", r"line 2: expected 2 rows of weights .*; got 1 \(for an edge list, start"),
])
def test_edge_list_errors_name_the_line(tmp_path, text, match):
    from hycosim.components.formation.graph import load_topology

    (tmp_path / "e.csv").write_text(text)
    with pytest.raises(ParameterError, match=match):
        load_topology(tmp_path / "e.csv")


def test_networkx_node_link_json_goes_through_networkx(tmp_path):
    import json

    import networkx as nx
    from hycosim.components.formation.graph import load_topology

    g = nx.DiGraph()
    g.add_node("A", leader=True)
    g.add_edges_from([("A", "B"), ("B", "C")], weight=2.0)
    (tmp_path / "nl.json").write_text(json.dumps(nx.node_link_data(g, edges="links")))
    topo = load_topology(tmp_path / "nl.json")
    assert list(topo.ids) == ["A", "B", "C"] and topo.directed and topo.leader_ids == ["A"]
    assert topo.adjacency[1, 0] == 2.0 and topo.adjacency[0, 1] == 0.0  # B hears A


@pytest.mark.parametrize("kind", ["spreadsheet", "edges"])
def test_leaders_by_id_work_on_both_csv_kinds_from_the_command_line(tmp_path, kind):
    from hycosim.studies.cli import main

    if kind == "spreadsheet":
        path = _spreadsheet_csv(tmp_path / "sheet.csv")[0]
    else:
        path = tmp_path / "edges.csv"
        path.write_text("source,target\r\nuav1,uav2\r\nuav2,uav3\r\nuav3,uav4\r\nuav4,uav1\r\n")
    assert main(["stability", "--topology", str(path), "--leaders", "uav1", "--out",
                 str(tmp_path / "r")]) == 0
    data = json.loads((tmp_path / "r" / "report.json").read_text())
    assert data["leader_ids"] == ["uav1"] and data["ids"] == ["uav1", "uav2", "uav3", "uav4"]
