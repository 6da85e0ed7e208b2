"""Topology files: builders, spreadsheet and edge-list CSV, networkx JSON, and leaders by id."""

from __future__ import annotations

import json

import networkx as nx
import numpy as np
import pytest
from hycosim.automaton import ParameterError
from hycosim.components.formation.graph import (
    build_topology,
    load_topology,
    paper_topology,
)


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
def test_leaders_by_id_work_on_both_csv_kinds_from_the_command_line(tmp_path, kind,
                                                                    monkeypatch):
    from hycosim.studies import stability_report
    from hycosim.studies.cli import main

    # the report's figures (drawn and checked by test_stability's CLI test) are most of a
    # run's time and not read here: empty images
    for figure in ("_poles_png", "_gain_map_png", "_root_locus_png", "_topology_png"):
        monkeypatch.setattr(stability_report, figure, lambda *a: b"")
    if kind == "spreadsheet":
        path = _spreadsheet_csv(tmp_path / "sheet.csv")[0]
    else:
        path = tmp_path / "edges.csv"
        path.write_text("source,target\r\nuav1,uav2\r\nuav2,uav3\r\nuav3,uav4\r\nuav4,uav1\r\n")
    assert main(["stability", "--topology", str(path), "--leaders", "uav1", "--out",
                 str(tmp_path / "r")]) == 0
    data = json.loads((tmp_path / "r" / "report.json").read_text())
    assert data["leader_ids"] == ["uav1"] and data["ids"] == ["uav1", "uav2", "uav3", "uav4"]
