"""Topology files: :func:`load_topology` reads the CSV, JSON and GraphML formats into a
:class:`~.topology.Topology` (nodes in the file's order), with one-line messages naming
the file, the row or key and what was expected."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from hycosim.automaton.exceptions import ParameterError

from .topology import MAX_WEIGHT, Topology, _truthy, natural_key

__all__ = ["load_topology"]


def load_topology(path: str | Path, leaders: Sequence[Any] | None = None, pinning: float = 1.0,
                  directed: bool = False) -> Topology:
    """Read a topology file; nodes keep the file's order.

    ``.csv``
        Read with the csv module: UTF-8 with or without a byte-order mark, any line
        ending, quoted cells, the separator sniffed (``,``, ``;``, tab, else spaces),
        ``#`` starts a comment. Either the N x N adjacency (``a_ij != 0`` when i takes
        information from j) with an optional header row of node ids (and then
        optionally the same id first on every row), or an edge list: a header
        ``source,target[,weight]`` (or ``from,to``) and one edge per row, nodes in the
        order they first appear; information flows from source to target (the target
        hears the source), and without ``directed`` both ways.
    ``.json``
        A bare N x N list, or ``{"adjacency": [[...]], "ids": [...], "labels": [...], "leaders":
        [...], "pinning": [...] or b, "directed": bool}`` (only ``adjacency``
        required), or ``{"nodes": [...], "edges": [...], "directed": bool}`` with
        nodes ``"id"`` or ``{"id", "label", "leader", "pinning"}`` and edges
        ``[source, target(, weight)]`` or ``{"source", "target", "weight"}``
        (``links`` is accepted for ``edges``); networkx's node-link format
        (``nx.node_link_data``: node objects with ``id``, link objects) is read by
        networkx itself. Without a node list the nodes are the edges' ids in natural order
        (``n2`` before ``n10``). In a directed graph information flows from source to
        target.
    ``.graphml``
        Read by networkx: node ids, a ``label``, a ``leader`` (bool) and a ``pinning``
        node attribute, a ``weight`` edge attribute; a directed file makes a
        directed topology.

    Explicit ``leaders`` (ids or indices) replace the file's leaders, all pinned with
    ``pinning``; without them the file's leaders are used, else agent 0.

    Raises
    ------
    ParameterError
        One line naming the file, the row or key, and what was expected.
    """
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"`topology` file {str(path)!r} does not exist.")
    suffix = path.suffix.lower()
    readers = {".csv": _read_csv, ".json": _read_json, ".graphml": _read_graphml}
    if suffix not in readers:
        raise ParameterError(f"`topology` file must be .csv, .json or .graphml; got "
                             f"{str(path)!r}.")
    try:
        topo = readers[suffix](path, pinning, directed)
        if leaders is not None:
            topo = topo.with_leaders(leaders, pinning)
        elif not topo.leaders:
            topo = topo.with_leaders([0], pinning)
    except ParameterError as exc:
        msg = str(exc)
        raise ParameterError(msg if msg.startswith("topology file") else
                             f"topology file {str(path)!r}: {msg}") from None
    return topo


def _fail(path: Path, where: str, what: str) -> ParameterError:
    return ParameterError(f"topology file {str(path)!r}, {where}: {what}")


def _number(path: Path, where: str, v: Any) -> float:
    try:
        x = float("nan" if isinstance(v, bool) else v)
    except (TypeError, ValueError):
        x = None
    if x is None or isinstance(v, bool):
        raise _fail(path, where, f"expected a number; got {v!r}.")
    if not np.isfinite(x) or x < 0 or x > MAX_WEIGHT:
        raise _fail(path, where, f"expected a finite number in [0, {MAX_WEIGHT:g}]; got {v!r}.")
    return x


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


#: Header cells that mark an edge-list CSV (lower case): source, target and weight columns.
_EDGE_HEADERS = {("source", "target"), ("from", "to"), ("src", "dst")}


def _csv_rows(path: Path) -> list[tuple[int, list[str]]]:
    """The file's non-empty rows as (line number, cells): UTF-8 with or without a BOM,
    any line ending, ``#`` comments, quotes; the separator sniffed among ``,``, ``;``
    and tab, else runs of spaces."""
    import csv

    try:
        text = path.read_bytes().decode("utf-8-sig")  # a spreadsheet's BOM goes
    except UnicodeDecodeError:
        raise _fail(path, "line 1", "expected UTF-8 text (a CSV adjacency matrix or edge "
                                    "list).") from None
    lines = [(k + 1, ln.split("#", 1)[0].strip()) for k, ln in enumerate(text.splitlines())]
    lines = [(k, ln) for k, ln in lines if ln]
    if not lines:
        raise _fail(path, "line 1", "expected an N x N adjacency matrix or an edge list; the "
                                    "file is empty.")
    sample = "\n".join(ln for _, ln in lines[:50])
    try:
        sep = csv.Sniffer().sniff(sample, delimiters=",;\t").delimiter
    except csv.Error:  # one column, or only spaces between the values
        sep = next((c for c in ";,\t" if c in sample), " ")
    reader = csv.reader([ln if sep != " " else " ".join(ln.split()) for _, ln in lines],
                        delimiter=sep, skipinitialspace=True)
    return [(k, [c.strip() for c in cells]) for (k, _), cells in zip(lines, reader, strict=True)]


def _read_csv(path: Path, pinning: float, directed: bool) -> Topology:
    rows = _csv_rows(path)
    k0, first = rows[0]
    if tuple(c.lower() for c in first[:2]) in _EDGE_HEADERS:
        return _csv_edges(path, rows, pinning, directed)
    ids = None
    if not all(_is_number(c) for c in first if c):
        ids = [c for c in first if c] if first and first[0] else [c for c in first[1:]]
        rows = rows[1:]
    n = len(ids) if ids is not None else len(rows[0][1]) if rows else 0
    A = np.zeros((n, n))
    if len(rows) != n:
        per = ", one per id of the header" if ids else ""
        hint = " (for an edge list, start the file with the header row source,target" \
            "[,weight])" if n in (2, 3) else ""
        raise _fail(path, f"line {rows[-1][0] if rows else k0}",
                    f"expected {n} rows of weights (a square N x N adjacency{per}); got "
                    f"{len(rows)}{hint}.")
    for r, (k, cells) in enumerate(rows):
        if len(cells) == n + 1 and not _is_number(cells[0]):
            if ids is not None and cells[0] != ids[r]:
                raise _fail(path, f"line {k}", f"expected row label {ids[r]!r} (the header's "
                                               f"order); got {cells[0]!r}.")
            cells = cells[1:]
        if len(cells) != n:
            raise _fail(path, f"line {k}", f"expected {n} values (a square N x N adjacency); "
                                           f"got {len(cells)}.")
        for c, v in enumerate(cells):
            if n in (2, 3) and not _is_number(v):  # most likely an edge list without header
                raise _fail(path, f"line {k}, column {c + 1}",
                            f"expected a number; got {v!r} (for an edge list, start the file "
                            f"with the header row source,target[,weight]).")
            A[r, c] = _number(path, f"line {k}, column {c + 1}", v)
    return Topology(A, 0.0, directed, path.stem, ids)


def _csv_edges(path: Path, rows: list, pinning: float, directed: bool) -> Topology:
    """An edge list: a header ``source,target[,weight]`` (or from,to), one edge per row;
    the nodes in the order they first appear. Information flows source -> target (the
    target hears the source); without ``directed`` every edge also runs back."""
    header = [c.lower() for c in rows[0][1]]
    if len(header) > 3 or (len(header) == 3 and header[2] != "weight"):
        raise _fail(path, f"line {rows[0][0]}", f"expected the edge-list header source,target"
                                                f"[,weight]; got {','.join(rows[0][1])!r}.")
    index: dict[str, int] = {}
    edges = []
    for k, cells in rows[1:]:
        if len(cells) not in (2, len(header)) or not cells[0] or not cells[1]:
            raise _fail(path, f"line {k}", f"expected {','.join(header)} (an edge); got "
                                           f"{','.join(cells)!r}.")
        s, t = cells[0], cells[1]
        if s == t:
            raise _fail(path, f"line {k}", f"expected two different nodes; got a self-loop on "
                                           f"{s!r}.")
        w = _number(path, f"line {k}, column 3", cells[2]) if len(cells) == 3 else 1.0
        for v in (s, t):
            index.setdefault(v, len(index))
        edges.append((index[s], index[t], w))
    if not edges:
        raise _fail(path, f"line {rows[0][0]}", "expected at least one edge below the header.")
    A = np.zeros((len(index), len(index)))
    for s, t, w in edges:
        A[t, s] = w  # the target takes information from the source
        if not directed:
            A[s, t] = w
    return Topology(A, 0.0, directed, path.stem, list(index))


def _keys(path: Path, where: str, d: Any, allowed: set[str], required: set[str]) -> dict:
    if not isinstance(d, dict):
        raise _fail(path, where, f"expected an object with keys {sorted(allowed)}; got "
                                 f"{type(d).__name__}.")
    from hycosim.automaton.exceptions import did_you_mean

    for k in d:
        if k not in allowed:
            raise _fail(path, f"{where} key {k!r}", f"unknown key{did_you_mean(k, allowed)}; "
                                                     f"allowed: {', '.join(sorted(allowed))}.")
    for k in required - set(d):
        raise _fail(path, where, f"expected key {k!r}.")
    return d


def _read_json(path: Path, pinning: float, directed: bool) -> Topology:
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise _fail(path, f"line {getattr(exc, 'lineno', 1)}",
                    f"expected JSON; {getattr(exc, 'msg', exc)}.") from None
    if isinstance(data, list):  # a bare N x N matrix
        data = {"adjacency": data}
    if isinstance(data, dict) and isinstance(data.get("links"), list) \
            and isinstance(data.get("nodes"), list) \
            and all(isinstance(v, dict) and "id" in v for v in data["nodes"]) \
            and all(isinstance(e, dict) for e in data["links"]):
        return _node_link(path, data, pinning, directed)
    top = {"adjacency", "ids", "labels", "leaders", "pinning", "directed", "name", "nodes",
           "edges", "links"}
    data = _keys(path, "top level", data, top, set())
    if "directed" in data:
        if not isinstance(data["directed"], bool):
            raise _fail(path, "key 'directed'", f"expected true or false; got "
                                                f"{data['directed']!r}.")
        directed = directed or data["directed"]
    name = str(data.get("name", path.stem))
    if "adjacency" in data:
        return _json_matrix(path, data, pinning, directed, name)
    if "edges" in data or "links" in data:
        return _json_edges(path, data, pinning, directed, name)
    raise _fail(path, "top level", "expected key 'adjacency' (an N x N matrix) or 'edges' (a "
                                   "list of [source, target, weight]).")


def _node_link(path: Path, data: dict, pinning: float, directed: bool) -> Topology:
    """networkx's node-link JSON (``nx.node_link_data``: ``nodes``, ``links``, ``directed``,
    ``multigraph``, ``graph``), read by networkx; a link source -> target means the target
    hears the source; ``leader``/``pinning``/``label`` node attributes as in GraphML."""
    import networkx as nx

    try:
        # both spellings of the links' key: networkx < 3.4 reads "links", later "edges"
        g = nx.node_link_graph({**data, "edges": data["links"]})
    except (KeyError, TypeError, ValueError, nx.NetworkXError) as exc:
        raise _fail(path, "node-link", f"expected networkx node-link data; {exc!r:.120}.") \
            from None
    for s, t, d in g.edges(data=True):
        if s == t:
            raise _fail(path, f"link {s!r} -> {t!r}", "expected two different nodes; got a "
                                                      "self-loop.")
        _number(path, f"link {s!r} -> {t!r} weight", d.get("weight", 1.0))
    if g.is_multigraph():
        g = nx.DiGraph(g) if g.is_directed() else nx.Graph(g)
    if directed and not g.is_directed():
        g = g.to_directed()
    name = str(data.get("graph", {}).get("name") or path.stem) \
        if isinstance(data.get("graph"), dict) else path.stem
    return Topology.from_networkx(g, None, pinning, name=name,
                                  directed=directed or g.is_directed())


def _str_list(path: Path, key: str, v: Any, n: int) -> list[str]:
    if not isinstance(v, list) or len(v) != n or not all(isinstance(s, (str, int)) for s in v):
        raise _fail(path, f"key {key!r}", f"expected a list of {n} names; got {v!r:.80}.")
    return [str(s) for s in v]


def _json_matrix(path: Path, data: dict, pinning: float, directed: bool, name: str) -> Topology:
    rows = data["adjacency"]
    if not isinstance(rows, list) or not rows:
        raise _fail(path, "key 'adjacency'", "expected a non-empty list of rows.")
    n = len(rows)
    A = np.zeros((n, n))
    for r, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != n:
            got = f"{len(row)} values" if isinstance(row, list) else repr(row)
            raise _fail(path, f"key 'adjacency' row {r}", f"expected {n} numbers (a square "
                                                          f"N x N matrix); got {got}.")
        for c, v in enumerate(row):
            A[r, c] = _number(path, f"key 'adjacency' row {r}, column {c}", v)
    ids = _str_list(path, "ids", data["ids"], n) if "ids" in data else None
    labels = _str_list(path, "labels", data["labels"], n) if "labels" in data else None
    topo = Topology(A, 0.0, directed, name, ids, labels)
    return _json_leaders(path, data, topo, pinning)


def _json_leaders(path: Path, data: dict, topo: Topology, pinning: float) -> Topology:
    n = topo.n
    if "pinning" in data:
        p = data["pinning"]
        if isinstance(p, list):
            if len(p) != n:
                raise _fail(path, "key 'pinning'", f"expected {n} gains (one per node); got "
                                                   f"{len(p)}.")
            b = np.array([_number(path, f"key 'pinning' item {k}", v) for k, v in enumerate(p)])
            if "leaders" not in data:
                return Topology(topo.adjacency, b, topo.directed, topo.name, topo.ids,
                                topo.labels)
        else:
            pinning = _number(path, "key 'pinning'", p)
    if "leaders" in data:
        ld = data["leaders"]
        if not isinstance(ld, list):
            raise _fail(path, "key 'leaders'", f"expected a list of node ids or indices; got "
                                               f"{ld!r}.")
        try:
            return topo.with_leaders(ld, pinning)
        except ParameterError as exc:
            raise _fail(path, "key 'leaders'", str(exc).removeprefix("`leaders`: ")) from None
    return topo


def _json_edges(path: Path, data: dict, pinning: float, directed: bool, name: str) -> Topology:
    edges = data.get("edges", data.get("links"))
    ekey = "edges" if "edges" in data else "links"
    if not isinstance(edges, list):
        raise _fail(path, f"key {ekey!r}", "expected a list of edges.")
    parsed = []
    for k, e in enumerate(edges):
        where = f"key {ekey!r} item {k}"
        if isinstance(e, dict):
            e = _keys(path, where, e, {"source", "target", "weight"}, {"source", "target"})
            s, t, w = e["source"], e["target"], e.get("weight", 1.0)
        elif isinstance(e, list) and len(e) in (2, 3):
            s, t, w = e[0], e[1], (e[2] if len(e) == 3 else 1.0)
        else:
            raise _fail(path, where, f"expected [source, target] or [source, target, weight] "
                                     f"or an object; got {e!r}.")
        parsed.append((str(s), str(t), _number(path, f"{where} weight", w)))
    nodes, labels, flags = [], [], []
    if "nodes" in data:
        if not isinstance(data["nodes"], list):
            raise _fail(path, "key 'nodes'", "expected a list of node ids or objects.")
        for k, v in enumerate(data["nodes"]):
            if isinstance(v, dict):
                v = _keys(path, f"key 'nodes' item {k}", v, {"id", "label", "leader", "pinning"},
                          {"id"})
                nodes.append(str(v["id"]))
                labels.append(str(v.get("label", v["id"])))
                b = _number(path, f"key 'nodes' item {k} pinning", v.get("pinning", pinning))
                flags.append(b if _truthy(v.get("leader", False)) else 0.0)
            elif isinstance(v, (str, int)) and not isinstance(v, bool):
                nodes.append(str(v))
                labels.append(str(v))
                flags.append(0.0)
            else:
                raise _fail(path, f"key 'nodes' item {k}", f"expected a node id or an object "
                                                           f"with 'id'; got {v!r}.")
        if len(set(nodes)) != len(nodes):
            raise _fail(path, "key 'nodes'", "expected distinct node ids.")
    else:
        nodes = sorted({x for s, t, _ in parsed for x in (s, t)}, key=natural_key)
        labels, flags = list(nodes), [0.0] * len(nodes)
    index = {v: k for k, v in enumerate(nodes)}
    n = len(nodes)
    if n == 0:
        raise _fail(path, f"key {ekey!r}", "expected at least one node.")
    A = np.zeros((n, n))
    for k, (s, t, w) in enumerate(parsed):
        for v in (s, t):
            if v not in index:
                raise _fail(path, f"key {ekey!r} item {k}", f"node {v!r} is not in 'nodes'.")
        if s == t:
            raise _fail(path, f"key {ekey!r} item {k}", f"expected two different nodes; got a "
                                                       f"self-loop on {s!r}.")
        A[index[t], index[s]] = w  # information flows source -> target: target hears source
        if not directed:
            A[index[s], index[t]] = w
    topo = Topology(A, np.array(flags), directed, name, nodes, labels)
    return _json_leaders(path, data, topo, pinning)


def _read_graphml(path: Path, pinning: float, directed: bool) -> Topology:
    import xml.etree.ElementTree as ET

    import networkx as nx

    try:
        g = nx.read_graphml(path)
    except (ET.ParseError, nx.NetworkXError, KeyError, ValueError, TypeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise _fail(path, "GraphML", f"expected a GraphML document; {first}.") from None
    if g.number_of_nodes() == 0:
        raise _fail(path, "GraphML", "expected at least one <node>.")
    for s, t, d in g.edges(data=True):
        if s == t:
            raise _fail(path, f"edge {s!r} -> {t!r}", "expected two different nodes; got a "
                                                      "self-loop.")
        _number(path, f"edge {s!r} -> {t!r} attribute 'weight'", d.get("weight", 1.0))
    for v, d in g.nodes(data=True):
        if "pinning" in d:
            _number(path, f"node {v!r} attribute 'pinning'", d["pinning"])
    if g.is_multigraph():
        g = nx.DiGraph(g) if g.is_directed() else nx.Graph(g)
    if directed and not g.is_directed():
        g = g.to_directed()
    return Topology.from_networkx(g, None, pinning, name=path.stem,
                                  directed=directed or g.is_directed())
