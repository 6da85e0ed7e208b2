"""Formation stability: the paper graph's eigenvalues and Lyapunov function, the A_hs
quadratic, the directed gain condition, and the stability command on k2 = 0."""

from __future__ import annotations

import json

import networkx as nx
import numpy as np
import pytest
from hycosim.automaton import ParameterError
from hycosim.components.formation.graph import (
    Topology,
    paper_topology,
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
        # the verdict comes from the poles of eig(G) at any size; dense_limit=0 only skips
        # what this check does not read (P, the settling time's 25 expm)
        assert holds == analyze(topo, k1, k2, dense_limit=0).hurwitz


def test_unreached_follower_and_leaderless_graph():
    A = np.array([[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]], float)
    topo = Topology.from_adjacency(A, [0], name="split")
    with pytest.raises(ParameterError, match=r"no leader reaches agent\(s\) \[2, 3\]"):
        topo.check()
    with pytest.raises(ParameterError, match=r"has no leader"):
        Topology(A, np.zeros(4), name="none").check()
    res = analyze(topo, 1.0, 2.0)
    assert not res.hurwitz and "No leader reaches agent(s) [2, 3]" in res.verdict


def test_common_lyapunov_over_sensing_topologies():
    subs = sensing_subtopologies(paper_topology())
    assert len(subs) == 14 and all(not t.unreached() for t in subs)
    # analyze's A (checked on one), without its P and settling time on each of the 14
    As = [a_hs(t.G, 1.0, 2.0) for t in subs]
    assert np.array_equal(analyze(subs[-1], 1.0, 2.0).A, As[-1])
    res = common_lyapunov(As)
    assert res["found"] and res["max_eig"] < 0
    P = res["P"]
    for A in As:
        assert np.max(np.linalg.eigvalsh(A.T @ P + P @ A)) < 0
    # An unstable member (k2 = 0 on every graph: purely imaginary poles) has none.
    none = common_lyapunov([a_hs(t.G, 1.0, 0.0) for t in subs[:3]])
    assert not none["found"] and "no common quadratic Lyapunov function" in none["statement"]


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
