"""The stability report and the stability command: graph files, exit codes, reports, the
attitude certificate and malformed files."""

from __future__ import annotations

import json
import signal
import threading

import networkx as nx
import numpy as np
import pytest
from hycosim.automaton import ParameterError
from hycosim.components.formation.graph import build_topology, load_topology, ring
from hycosim.components.formation.stability import (
    DENSE_LIMIT,
    a_hs,
    analyze,
    poles,
    sensing_subtopologies,
)
from hycosim.studies.cli import main as cli


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt
    plt.close("all")


def _err_line(capsys) -> list[str]:
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


# -- topologies as written -----------------------------------------------------------------
def _uav_graphml(path):
    """Five agents with string ids in a non-alphabetical order, leader flag on uav10,
    one edge of weight 2.5."""
    g = nx.Graph()
    for v in ("uav3", "uav1", "uav10", "uav2", "uav4"):
        g.add_node(v, leader=(v == "uav10"), label=v.upper())
    g.add_edge("uav3", "uav1", weight=1.0)
    g.add_edge("uav1", "uav10", weight=2.5)
    g.add_edge("uav10", "uav2", weight=1.0)
    g.add_edge("uav2", "uav4", weight=1.0)
    g.add_edge("uav4", "uav3", weight=1.0)
    nx.write_graphml(g, path)


def test_graphml_ids_leaders_weights_follow_the_file(tmp_path, capsys):
    f = tmp_path / "uavs.graphml"
    _uav_graphml(f)
    t = load_topology(f)
    assert t.ids == ("uav3", "uav1", "uav10", "uav2", "uav4")  # the file's order
    assert t.leader_ids == ["uav10"] and t.leaders == [2]
    assert t.adjacency[1, 2] == t.adjacency[2, 1] == 2.5 and t.labels[0] == "UAV3"
    out = tmp_path / "r"
    assert cli(["stability", "--topology", str(f), "--out", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["leader_ids"] == ["uav10"] and data["ids"] == list(t.ids)
    assert "leaders (ids) | uav10 |" in (out / "report.md").read_text()
    # --leaders by id (and by index) replaces the file's leader.
    assert cli(["stability", "--topology", str(f), "--leaders", "uav1,uav4", "--force", "--out",
                str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["leader_ids"] == ["uav1", "uav4"]
    assert build_topology(str(f), leaders=["0"]).leader_ids == ["uav3"]
    # The drawing shows the ids and the edge weights, not indices.
    from hycosim.studies.stability_report import topology_figure

    texts = {x.get_text() for x in topology_figure(t).axes[0].texts}
    assert set(t.ids) <= texts and "2.5" in texts and "0" not in texts


# -- the directed ring and --check -------------------------------------------------------------
def _directed_ring_csv(path, n=12):
    A = np.zeros((n, n))
    for i in range(n):
        A[i, (i - 1) % n] = 1.0  # agent i hears only its predecessor
    np.savetxt(path, A, delimiter=",", fmt="%g")
    return A


def test_directed_ring_check_exit_codes_and_bound(tmp_path, capsys):
    f = tmp_path / "ring.csv"
    A = _directed_ring_csv(f)
    args = ["stability", "--topology", str(f), "--directed", "--k1", "1", "--force", "--out",
            str(tmp_path / "r")]
    assert cli(args + ["--k2", "1", "--check"]) == 1
    cap = capsys.readouterr()
    assert "directed gain condition k2^2/k1 > 4.481 violated (k2^2/k1 = 1)" in cap.err
    assert "VIOLATED" in cap.out and "needs k2 > 2.117" in cap.out
    assert "GROWTH rate 0.2655 /s (unstable)" in cap.out  # the slowest mode, named
    data = json.loads((tmp_path / "r" / "report.json").read_text())
    assert data["gain_condition"]["bound"] == pytest.approx(4.4807, abs=1e-3)
    assert data["all_stable"] is False
    assert cli(args + ["--k2", "3", "--check"]) == 0
    # Without --check an unstable verdict is a report, not a failure.
    assert cli(args + ["--k2", "1"]) == 0
    # The built-in directed ring is that ring (the undirected one has bound 0).
    t = build_topology("ring", 12, [0], directed=True)
    assert np.array_equal(t.adjacency, A) and t.directed
    res = analyze(t, 1.0, 1.0)
    assert res.gain_bound == pytest.approx(4.4807, abs=1e-3) and not res.hurwitz
    assert analyze(build_topology("ring", 12, [0]), 1.0, 1.0).hurwitz


def test_undirected_hint_names_the_flag(tmp_path, capsys):
    _directed_ring_csv(tmp_path / "ring.csv")
    assert cli(["stability", "--topology", str(tmp_path / "ring.csv"), "--out",
                str(tmp_path / "r")]) == 2
    err = _err_line(capsys)
    assert len(err) == 1 and "--directed" in err[0] and "ring.csv" in err[0]


def test_poles_modes_and_a_large_complete_graph_above_the_dense_limit(tmp_path, capsys):
    t = build_topology("paper")
    res = analyze(t, 1.0, 2.0)
    assert np.allclose(res.eig_G.real, [0.1864, 2.4707, 4.0000, 4.3429], atol=5e-5)
    assert res.max_real_part == pytest.approx(-0.1864, abs=5e-5)
    dense = np.linalg.eigvals(res.A)
    assert np.allclose(np.sort_complex(dense), np.sort_complex(res.eig_A), atol=1e-9)
    slow = res.slowest
    # mu = 0.1864: omega_n = sqrt(k1 mu), zeta = k2 sqrt(mu/k1) / 2, pole pair -zeta wn +- ...
    mu = slow["mu"][0]
    assert slow["natural_frequency"] == pytest.approx(np.sqrt(mu))
    assert slow["damping_ratio"] == pytest.approx(np.sqrt(mu))
    s = complex(*slow["poles"][0])
    assert abs(s) == pytest.approx(slow["natural_frequency"]) and -s.real == \
        pytest.approx(slow["decay_rate"])
    # Large: only the spectrum, no dense P; multiplicities counted.
    n = DENSE_LIMIT + 50
    big = analyze(build_topology("complete", n, [0]), 1.0, 2.0)
    assert big.P is None and big.A is None and big.hurwitz
    assert sum(m["multiplicity"] for m in big.modes) == n
    roots = poles(big.eig_G, 1.0, 2.0).ravel()
    assert np.all(np.abs(roots ** 2 + 2 * np.repeat(big.eig_G, 2) * roots
                         + np.repeat(big.eig_G, 2)) < 1e-8 * np.maximum(1, np.abs(roots) ** 2))
    assert cli(["stability", "--topology", "complete", "--agents", str(n), "--out",
                str(tmp_path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["lyapunov"] is None and data["G"] is None and data["dense"] is False
    md = (tmp_path / "report.md").read_text()
    assert f"not computed: {n} agents > {DENSE_LIMIT}" in md
    assert not (tmp_path / "topology.png").exists()


def test_report_files_first_lines_and_html(tmp_path):
    assert cli(["stability", "--out", str(tmp_path)]) == 0
    md = (tmp_path / "report.md").read_text().splitlines()
    assert md[0].startswith("# Stability report")
    assert "per translational axis" in md[2] or "ONE translational axis" in md[2]
    assert md[4].startswith("**Verdict.**") and "STABLE" in md[4]
    assert md[6].startswith("**Slowest mode.**") and "damping ratio 0.4317" in md[6]
    html = (tmp_path / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 4 and "src=\"poles.png\"" not in html
    data = json.loads((tmp_path / "report.json").read_text())
    P = np.array(data["lyapunov"]["P"])
    A = a_hs(np.array(data["G"]), 1.0, 2.0)
    assert np.allclose(A.T @ P + P @ A, -np.eye(8), atol=1e-9)
    assert data["inputs"]["topology"] == "paper" and data["gain_map"]["bound"] == 0.0


# -- the switched attitude loop --------------------------------------------------------------
@pytest.fixture(scope="module")
def paper_noise():
    from hycosim.studies.stability_report import attitude_analysis

    return attitude_analysis("paper-noise")


def test_attitude_common_lyapunov_certificate_checks_independently(paper_noise, tmp_path,
                                                                   capsys):
    a = paper_noise
    assert a["common_lyapunov_found"] is True and a["min_dwell_steps"] == 0
    P = np.array(a["P"])
    assert np.linalg.eigvalsh(P)[0] > 0
    for M in a["matrices"].values():
        M = np.array(M)
        D = M.T @ P @ M - P
        assert np.linalg.eigvalsh(0.5 * (D + D.T))[-1] < 0  # V decreases in every mode
    assert all(s["covered"] for s in a["settings"])
    assert cli(["stability", "--attitude", "paper-noise", "--out", str(tmp_path),
                "--check"]) == 0
    out = capsys.readouterr().out
    assert "A common quadratic Lyapunov function V = s' P s exists for MPC and TUBE" in out
    data = json.loads((tmp_path / "report.json").read_text())
    assert data["attitude"]["P"] == a["P"] and data["inputs"]["k2"] == 2.0
    assert "## Switched attitude loop: scenario `paper-noise`" in \
        (tmp_path / "report.md").read_text()


# -- sensing range and malformed input ---------------------------------------------------------
def test_sensing_lmi_counts_and_refuses_large_graphs(tmp_path, capsys):
    assert cli(["stability", "--sensing", "--out", str(tmp_path), "--json"]) == 0
    c = json.loads(capsys.readouterr().out)["common_lyapunov"]
    assert c["subsets_checked"] == 31 and c["topologies"] == 14 and c["found"]
    with pytest.raises(ParameterError, match=r"topology 'ring' has 12 agent pairs "
                                             r"\(2\^12 - 1 = 4095 subsets\), beyond the limit "
                                             r"of 10 pairs"):
        sensing_subtopologies(ring(12))


MALFORMED = {
    "bad.csv": ("0,1\n1,a\n", r"/bad.csv', line 2, column 2: expected a number; got 'a'"),
    "ragged.csv": ("0,1,1\n1,0\n1,1,0\n", r"/ragged.csv', line 2: expected 3 values"),
    "short.csv": ("0,1,1\n1,0,1\n", r"/short.csv', line 2: expected 3 rows"),
    "huge.csv": ("0,1e308\n1e308,0\n", (r"/huge.csv', line 1, column 2: expected a finite "
                                       r"number in \[0, 1e\+12\]; got '1e308'")),
    "neg.csv": ("0,-1\n-1,0\n", r"/neg.csv', line 1, column 2: expected a finite number"),
    "label.csv": (",a,b\na,0,1\nc,1,0\n", r"/label.csv', line 3: expected row label 'b'"),
    "garbage.graphml": ("<graphml><node id=", (r"/garbage.graphml', GraphML: expected a "
                                              r"GraphML document")),
    "weight.graphml": (('<?xml version="1.0"?><graphml xmlns="http://graphml.graphdrawing.org/'
                       'xmlns"><key id="w" for="edge" attr.name="weight" attr.type="string"/>'
                       '<graph edgedefault="undirected"><node id="a"/><node id="b"/>'
                       '<edge source="a" target="b"><data key="w">heavy</data></edge>'
                       '</graph></graphml>'),
                       (r"/weight.graphml', edge 'a' -> 'b' attribute 'weight': expected a "
                       r"number; got 'heavy'")),
    "ragged.json": ('{"adjacency": [[0, 1], [1]]}', (r"/ragged.json', key 'adjacency' row 1: "
                                                    r"expected 2 numbers")),
    "pin.json": ('{"adjacency": [[0, 1], [1, 0]], "pinning": [1]}',
                 r"/pin.json', key 'pinning': expected 2 gains"),
    "syntax.json": ('{"adjacency": [[0, 1], [1, 0]', r"/syntax.json', line 1: expected JSON"),
    "key.json": ('{"adjacency": [[0, 1], [1, 0]], "leader": [0]}',
                 r"/key.json', top level key 'leader': unknown key \(did you mean 'leaders'\?\)"),
    "lead.json": ('{"adjacency": [[0, 1], [1, 0]], "leaders": ["x"]}',
                  r"/lead.json', key 'leaders': 'x' is neither a node id"),
    "edge.json": ('{"nodes": ["a", "b"], "edges": [["a", "c"]]}',
                  r"/edge.json', key 'edges' item 0: node 'c' is not in 'nodes'"),
    "inf.json": ('{"adjacency": [[0, 1e400], [1, 0]]}', (r"/inf.json', key 'adjacency' row 0, "
                                                        r"column 1: expected a finite number")),
}


@pytest.mark.parametrize("name", sorted(MALFORMED))
def test_malformed_files_are_one_clear_line_exit_2(tmp_path, capsys, name):
    text, pattern = MALFORMED[name]
    (tmp_path / name).write_text(text)
    with pytest.raises(ParameterError, match=pattern):
        load_topology(tmp_path / name)
    assert cli(["stability", "--topology", str(tmp_path / name), "--out",
                str(tmp_path / "r")]) == 2
    err = _err_line(capsys)
    assert len(err) == 1 and err[0].startswith("hycosim stability: error: topology file")
    assert name in err[0]


def test_leaders_by_index_on_builtins_and_sparse_G(tmp_path, capsys):
    assert cli(["stability", "--topology", "ring", "--agents", "6", "--leaders", "0,3",
                "--out", str(tmp_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["leaders"] == [0, 3]
    assert cli(["stability", "--topology", "ring", "--agents", "6", "--leaders", "0,x",
                "--out", str(tmp_path)]) == 2
    err = _err_line(capsys)
    assert len(err) == 1 and "'x' is neither a node id of topology 'ring'" in err[0]
    t = build_topology("grid", 12, [0, 5], pinning=2.0)
    assert np.array_equal(t.G_sparse().toarray(), t.G) and t.G_sparse().nnz == 12 + 2 * 17


# -- settling from the matrix exponential (non-normal A_HS) -----------------------------------
def _chain(tmp_path):
    """A -> B -> C -> D, leader A: G is a Jordan block, A_HS has an 8-fold eigenvalue -1."""
    p = tmp_path / "chain.json"
    p.write_text(json.dumps({"nodes": [{"id": "A", "leader": True}, "B", "C", "D"],
                             "edges": [["A", "B"], ["B", "C"], ["C", "D"]], "directed": True}))
    return p


def test_the_report_of_the_chain_shows_what_was_analysed_and_how_to_redo_it(tmp_path, capsys):
    chain = _chain(tmp_path)
    argv = ["stability", "--topology", str(chain), "--out", str(tmp_path / "r")]
    assert cli(argv) == 0
    md = (tmp_path / "r" / "report.md").read_text()
    data = json.loads((tmp_path / "r" / "report.json").read_text())
    assert data["inputs"] == {"topology": str(chain), "agents": 4, "leaders": ["A"],
                              "pinning": [1.0], "directed": True, "k1": 1.0, "k2": 2.0}
    assert data["requested"]["leaders"] is None  # what was asked: the file's leaders
    assert f"Analysed: topology = {chain}, agents = 4, leaders = ['A'], pinning = [1.0], " \
           f"directed = True, k1 = 1.0, k2 = 2.0." in md
    assert "**Settling.** 2 % settling 10.37 s" in md
    assert "which non-normality (transients passed along the graph) makes too short" in md
    prov = data["provenance"]
    assert prov["command"] == "hycosim " + " ".join(argv) and prov["hycosim"]
    assert f"Reproduce with `{prov['command']}`." in md and prov["date"] in md
    rates = [m["decay_rate"] for m in data["modes"]]
    assert rates == sorted(rates)


@pytest.mark.skipif(not hasattr(signal, "pthread_kill"), reason="needs pthread_kill")
def test_an_interrupted_wait_leaves_its_running_work_marked_abandoned():
    # the signal's exception lands in the wait: the work still runs, and the command line
    # must know (a Thread.join interrupted there marked the thread as stopped: the
    # interpreter was then finalised beside a live LAPACK call, a segfault at exit)
    from hycosim.studies import cli as cli_mod
    from hycosim.studies import stability_report as sr

    release, started = threading.Event(), threading.Event()

    def work():
        started.set()
        release.wait(30)
        return 1

    def interrupt():
        started.wait(30)  # the main thread starting the work or waiting on it: both count
        signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)

    before = len(sr.ABANDONED)
    threading.Thread(target=interrupt, daemon=True).start()
    try:
        with pytest.raises(KeyboardInterrupt):
            sr.answering(work)
        assert len(sr.ABANDONED) == before + 1
        assert cli_mod._native_work_abandoned()
    finally:
        release.set()
    sr.ABANDONED[-1].wait(30)
    assert not cli_mod._native_work_abandoned()
    del sr.ABANDONED[before:]
