"""Things to look at: a drawing of a :class:`~automaton.diagram.Diagram` (blocks, their
ports and the wires) and the rich displays of diagrams and traces in Jupyter.

The drawing is a layered layout: the wires form a directed graph (networkx); the wires that
close a loop are set aside (those leaving a block without direct feedthrough, such as a
plant, then what a depth-first search in declaration order finds), every other block goes
one layer right of its furthest source, the blocks of a layer are ordered
by the barycentre of their neighbours (a few sweeps, which untangles most crossings), and
the loop-closing wires run back beneath the blocks. matplotlib draws it (no graphviz
needed) into a figure that is not registered with pyplot, so nothing has to be closed; it
saves as SVG, PNG or PDF by the file's suffix.
"""

from __future__ import annotations

import html
import io
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .block import port_shape

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .diagram import Diagram
    from .trace import Trace

__all__ = ["draw_diagram", "diagram_svg", "diagram_html", "trace_figure", "trace_html"]

_PORT_DY = 0.42   # vertical spacing of ports (layout units)
_GAP_X = 1.6      # horizontal gap between layers
_GAP_Y = 0.6      # vertical gap between blocks of a layer


def _layers(diagram: Diagram) -> tuple[dict[str, int], set[tuple[str, str]]]:
    """Each block's layer, and the (src, dst) pairs whose wires close a loop."""
    import networkx as nx

    g = nx.DiGraph()
    g.add_nodes_from(diagram.blocks)
    g.add_edges_from((c.src, c.dst) for c in diagram.connections if c.src != c.dst)
    # A loop is closed where a block's output does not depend on its inputs now (a plant, an
    # estimator, a delay): those wires run back, so a loop reads reference -> controller ->
    # plant, as drawn by hand. What is left of a cycle (an algebraic loop) is broken where a
    # depth-first search in declaration order comes back to a block on its stack.
    comp = {n: i for i, cc in enumerate(nx.strongly_connected_components(g)) for n in cc}
    blocks = diagram.blocks
    back: set[tuple[str, str]] = {(a, b) for a, b in g.edges if comp[a] == comp[b]
                                  and not blocks[a].feedthrough and blocks[a].inputs}
    rest = g.copy()
    rest.remove_edges_from(back)
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    for root in diagram.blocks:  # declaration order: the diagram's reading order
        if root in state:
            continue
        stack = [(root, iter(rest.successors(root)))]
        state[root] = 1
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                state[node] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                back.add((node, nxt))
            elif nxt not in state:
                state[nxt] = 1
                stack.append((nxt, iter(rest.successors(nxt))))
    dag = g.copy()
    dag.remove_edges_from(back)
    layer: dict[str, int] = {}
    for n in nx.topological_sort(dag):
        layer[n] = max((layer[p] + 1 for p in dag.predecessors(n)), default=0)
    return layer, back


def _ordered(diagram: Diagram, layer: dict[str, int]) -> list[list[str]]:
    """The blocks of each layer, ordered by the barycentre of their neighbours."""
    n_layers = max(layer.values(), default=-1) + 1
    rows: list[list[str]] = [[] for _ in range(n_layers)]
    for name in diagram.blocks:
        rows[layer[name]].append(name)
    # each wire end as (block, the port's place on its side, 0..1): a block lines up with
    # the ports it feeds or reads, not only with the blocks
    nbrs: dict[str, list[tuple[str, float]]] = {n: [] for n in diagram.blocks}
    for c in diagram.connections:
        ins, outs = list(diagram.blocks[c.dst].inputs), list(diagram.blocks[c.src].outputs)
        nbrs[c.src].append((c.dst, (ins.index(c.dst_port) + 1) / (len(ins) + 1)))
        nbrs[c.dst].append((c.src, (outs.index(c.src_port) + 1) / (len(outs) + 1)))
    for sweep in range(4):
        pos = {n: i for row in rows for i, n in enumerate(row)}
        order = range(1, n_layers) if sweep % 2 == 0 else range(n_layers - 2, -1, -1)
        for li in order:
            def key(n: str, li: int = li, pos: dict[str, int] = pos) -> float:
                ref = [pos[m] + f for m, f in nbrs[n] if layer[m] != li]
                return float(np.mean(ref)) if ref else float(pos[n])
            rows[li].sort(key=key)
            pos.update({n: i for i, n in enumerate(rows[li])})
    return rows


def _kind(block) -> str:
    """The block's type, and its period when it is discrete."""
    return type(block).__name__ + ("" if block.period is None else f"  h={block.period:g}")


def _size(spec) -> str:
    shape = port_shape(spec)
    return "" if shape == (1,) else " " + "x".join(map(str, shape))


def draw_diagram(diagram: Diagram, path: str | Path | None = None) -> Figure:
    """Draw ``diagram``: a box per block (name, type, input ports on the left, outputs on
    the right, with their sizes and, up to three, their components' names), a wire per
    connection (a ``~`` on a wire with a transform), fixed inputs as their values. Saved
    to ``path`` when given (SVG, PNG or PDF by its suffix). Returns the matplotlib figure
    (not registered with pyplot)."""
    from matplotlib.figure import Figure
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch
    from matplotlib.path import Path as MPath

    layer, back = _layers(diagram)
    rows = _ordered(diagram, layer)
    chars = max((max(len(n) + 2, 0.75 * len(_kind(b))) for n, b in diagram.blocks.items()),
                default=4)
    ports_w = max((len(p) + len(_size(s)) + sum(len(x) + 2 for x in
                                                 (getattr(b, "port_labels", None) or {})
                                                 .get(p, [])[:3])
                   for b in diagram.blocks.values()
                   for p, s in {**b.inputs, **b.outputs}.items()), default=1)
    width = max(1.6, 0.13 * max(chars, 2 * ports_w + 2))
    box: dict[str, tuple[float, float, float, float]] = {}  # x0, y_top, w, h
    for li, row in enumerate(rows):
        y = 0.0
        for n in row:
            b = diagram.blocks[n]
            h = max(len(b.inputs), len(b.outputs), 1) * _PORT_DY + 0.75
            box[n] = (li * (width + _GAP_X), -y, width, h)
            y += h + _GAP_Y
    # centre the layers on one another
    for row in rows:
        if row:
            top, bottom = box[row[0]][1], box[row[-1]][1] - box[row[-1]][3]
            shift = -(top + bottom) / 2
            for n in row:
                x0, yt, w, h = box[n]
                box[n] = (x0, yt + shift, w, h)

    def port_xy(name: str, port: str, side: str) -> tuple[float, float]:
        x0, yt, w, h = box[name]
        b = diagram.blocks[name]
        ports = list(b.inputs if side == "in" else b.outputs)
        area = max(len(b.inputs), len(b.outputs), 1) * _PORT_DY  # below the two titles
        y = yt - 0.6 - area * (ports.index(port) + 0.5) / len(ports)
        return (x0 if side == "in" else x0 + w), y

    xs = [v[0] for v in box.values()] + [v[0] + v[2] for v in box.values()]
    ys = [v[1] for v in box.values()] + [v[1] - v[3] for v in box.values()]
    if not box:
        xs, ys = [0.0, 1.0], [0.0, -1.0]
    y_floor = min(ys) - 0.5
    n_back = sum(1 for c in diagram.connections if (c.src, c.dst) in back or c.src == c.dst)
    x_lo, x_hi = min(xs) - 1.2, max(xs) + 1.0
    y_lo, y_hi = y_floor - 0.45 * n_back - 0.3, max(ys) + 0.4
    scale = 0.62  # inches per layout unit
    fig = Figure(figsize=(max(3.0, (x_hi - x_lo) * scale), max(2.0, (y_hi - y_lo) * scale)))
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y_lo, y_hi)
    ax.set_aspect("equal")
    ax.axis("off")
    for n, (x0, yt, w, h) in box.items():
        b = diagram.blocks[n]
        discrete = b.period is not None
        ax.add_patch(FancyBboxPatch((x0, yt - h), w, h, boxstyle="round,pad=0,rounding_size=0.12",
                                    fc="#eef3fb" if not discrete else "#fbf3e6",
                                    ec="#33507a" if not discrete else "#8a5a14", lw=1.2))
        ax.text(x0 + w / 2, yt - 0.22, n, ha="center", va="center", fontsize=9,
                fontweight="bold")
        ax.text(x0 + w / 2, yt - 0.48, _kind(b), ha="center", va="center", fontsize=6.5,
                color="#555555")
        for side, ports in (("in", b.inputs), ("out", b.outputs)):
            for p, spec in ports.items():
                px, py = port_xy(n, p, side)
                ax.plot([px], [py], marker="o", ms=3.2, color="#33507a")
                names = (getattr(b, "port_labels", None) or {}).get(p) or []
                named = f" ({', '.join(names)})" if 0 < len(names) <= 3 else ""
                ax.text(px + (0.08 if side == "in" else -0.08), py, p + _size(spec) + named,
                        ha="left" if side == "in" else "right", va="center", fontsize=6.5)
    k_back = 0
    for c in diagram.connections:
        x1, y1 = port_xy(c.src, c.src_port, "out")
        x2, y2 = port_xy(c.dst, c.dst_port, "in")
        if (c.src, c.dst) in back or c.src == c.dst or x2 <= x1:
            k_back += 1
            yb = y_floor - 0.45 * (k_back - 1)
            jog = 0.2 + 0.13 * ((k_back - 1) % 6)  # each its own vertical lane
            verts = [(x1, y1), (x1 + jog, y1), (x1 + jog, yb), (x2 - jog, yb), (x2 - jog, y2),
                     (x2, y2)]
            codes = [MPath.MOVETO] + [MPath.LINETO] * 5
            color = "#a33b3b"
        else:
            dx = max(0.4, (x2 - x1) / 2)
            verts = [(x1, y1), (x1 + dx, y1), (x2 - dx, y2), (x2, y2)]
            codes = [MPath.MOVETO, MPath.CURVE4, MPath.CURVE4, MPath.CURVE4]
            color = "#33507a"
        ax.add_patch(FancyArrowPatch(path=MPath(verts, codes), arrowstyle="-|>",
                                     mutation_scale=8, lw=1.0, color=color))
        if c.transform is not None:
            mx, my = verts[len(verts) // 2]
            ax.text(mx, my + 0.12, "~", ha="center", fontsize=9, color=color)
    for (n, p), value in diagram.fixed_inputs.items():
        px, py = port_xy(n, p, "in")
        v = np.asarray(value)
        text = np.array2string(v.reshape(-1)[:3], precision=3, separator=",") + \
            ("..." if v.size > 3 else "")
        ax.plot([px - 0.3, px], [py, py], color="#777777", lw=0.8)
        ax.text(px - 0.32, py, "=" + text, ha="right", va="center", fontsize=6,
                color="#555555")
    if path is not None:
        fig.savefig(path, bbox_inches="tight")
    return fig


def diagram_svg(diagram: Diagram) -> str:
    """The drawing as SVG text."""
    buf = io.StringIO()
    draw_diagram(diagram).savefig(buf, format="svg", bbox_inches="tight",
                                      metadata={"Date": None})
    return buf.getvalue()


def diagram_html(diagram: Diagram) -> str:
    """The drawing and one line on the wiring: blocks, wires, and the evaluation order or
    what :meth:`~automaton.diagram.Diagram.build` refuses."""
    from .exceptions import WiringError

    try:
        status = "evaluation order: " + " &rarr; ".join(html.escape(n) for n in diagram.build())
    except WiringError as exc:
        status = f"<b>not runnable</b>: {html.escape(str(exc))}"
    svg = diagram_svg(diagram)
    svg = svg[svg.index("<svg"):]  # inline: no XML prolog
    return (f"<div><div>{svg}</div><p style='font-size:small'>Diagram: "
            f"{len(diagram.blocks)} blocks, {len(diagram.connections)} wires, "
            f"{len(diagram.fixed_inputs)} fixed inputs; {status}</p></div>")


def trace_figure(trace: Trace, names: list[str]) -> Figure:
    """A small figure of signals ``names`` against time (up to six components each), one
    panel per signal; not registered with pyplot."""
    from matplotlib.figure import Figure

    t = trace.t
    fig = Figure(figsize=(6.0, 0.6 + 1.1 * len(names)))
    axs = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    for ax, n in zip(axs, names, strict=True):
        v = trace.signals[n].reshape(len(t), -1)
        cols = trace.labels.get(n) or [f"{n}[{j}]" for j in range(v.shape[1])]
        for j in range(min(v.shape[1], 6)):
            ax.plot(t, v[:, j], lw=0.9, label=cols[j] if j < len(cols) else None)
        ax.set_ylabel(n, fontsize=7)
        ax.tick_params(labelsize=6)
        if v.shape[1] > 1:
            ax.legend(fontsize=5.5, loc="best", ncol=min(3, v.shape[1]))
    axs[-1].set_xlabel("time [s]", fontsize=7)
    fig.tight_layout(pad=0.3)
    return fig


def trace_html(trace: Trace, *, max_signals: int = 4, max_rows: int = 40) -> str:
    """A small plot of the first ``max_signals`` signals and the table of every signal
    (shape, components, units, final value, range), for Jupyter."""
    t = trace.t
    names = list(trace.signals)
    span = f"{len(t)} samples, t = {t[0]:.6g} .. {t[-1]:.6g} s" if len(t) else "empty"
    parts = [f"<div><p><b>Trace</b>: {span}; {len(names)} signals, "
             f"{len(trace.modes)} automata, {len(trace.jumps)} jumps</p>"]
    shown = [n for n in names if np.issubdtype(trace.signals[n].dtype, np.number)]
    shown = shown[:max_signals]
    if shown and len(t) > 1:
        buf = io.StringIO()
        trace_figure(trace, shown).savefig(buf, format="svg", metadata={"Date": None})
        svg = buf.getvalue()
        parts.append(svg[svg.index("<svg"):])
    rows = []
    for n in names[:max_rows]:
        v = trace.signals[n]
        cols = trace.labels.get(n) or []
        units = sorted(set(trace.units.get(n, ())) - {""})
        if np.issubdtype(v.dtype, np.number) and v.size:
            flat = v.reshape(len(t), -1)
            last = np.array2string(flat[-1][:4], precision=4, separator=", ") + \
                ("..." if flat.shape[1] > 4 else "")
            rng = f"{np.nanmin(flat):.4g} .. {np.nanmax(flat):.4g}"
        else:
            last, rng = "", ""
        comp = ", ".join(cols[:4]) + (", ..." if len(cols) > 4 else "")
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in (
            n + (f" x {trace.fleets[n]}" if n in trace.fleets else ""),
            tuple(v.shape[1:]), comp, ", ".join(units), last, rng)) + "</tr>")
    more = f"<p>... and {len(names) - max_rows} more</p>" if len(names) > max_rows else ""
    for a, idx in trace.modes.items():
        mn = trace.mode_names.get(a, [])
        final = mn[int(idx[-1])] if len(idx) and int(idx[-1]) < len(mn) else ""
        rows.append(f"<tr><td>{html.escape(a)}.mode</td><td>()</td>"
                    f"<td>{html.escape(', '.join(mn))}</td><td></td>"
                    f"<td>{html.escape(final)}</td><td></td></tr>")
    parts.append("<table style='font-size:small'><thead><tr><th>signal</th><th>shape</th>"
                 "<th>components</th><th>units</th><th>final</th><th>range</th></tr>"
                 "</thead><tbody>" + "".join(rows) + f"</tbody></table>{more}</div>")
    return "".join(parts)
