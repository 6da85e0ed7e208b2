"""Diagrams: blocks plus explicit connections ``source.port -> target.port``.

A reference ``"block.port"`` is read up to its first dot as the block (block names
have no dots) and after it as the port, so a port may carry any name, dots
included: ``"crane.sensor.y[1]"`` is port ``sensor.y[1]`` of block ``crane`` (the
FMI names of an FMU's variables are its ports' names).

:meth:`Diagram.build` checks every connection for names and sizes, that each
input is connected exactly once or given an explicit value, and computes the
evaluation order from a networkx DiGraph of the direct-feedthrough edges (an
edge ``A -> B`` exists when an output of A feeds an input of B and B has
direct feedthrough), in declaration order where the edges leave a choice. A
cycle in that graph is an algebraic loop: an error that names the blocks on it.
The order is computed without networkx (whose import would dominate a short
run's start-up); :meth:`Diagram.feedthrough_graph` gives the same graph as a
networkx DiGraph.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Iterable

import numpy as np

from .block import Block, port_shape
from .exceptions import AlgebraicLoopError, ParameterError, WiringError, did_you_mean
from .loops import kahn

if TYPE_CHECKING:
    from pathlib import Path

    import networkx as nx
    from matplotlib.figure import Figure

__all__ = ["Diagram", "Connection"]


@dataclass(frozen=True)
class Connection:
    """One wire from ``src.src_port`` to ``dst.dst_port``; ``transform``, when given,
    maps the source's value to the target's on the wire itself (no block, no delay)."""

    src: str
    src_port: str
    dst: str
    dst_port: str
    transform: Callable[[np.ndarray], np.ndarray] | None = None

    def __str__(self) -> str:
        via = "" if self.transform is None else f" via {self.transform!r}"
        return f"{self.src}.{self.src_port} -> {self.dst}.{self.dst_port}{via}"


class Diagram:
    """A set of named blocks and the wires between them.

    Examples
    --------
    >>> d = Diagram()
    >>> src = d.add(Constant("c", [1.0]))            # doctest: +SKIP
    >>> d.connect("c.out", "gain.in")                # doctest: +SKIP
    """

    def __init__(self, blocks: Iterable[Block] = ()):
        self.blocks: dict[str, Block] = {}
        self.connections: list[Connection] = []
        self.fixed_inputs: dict[tuple[str, str], np.ndarray] = {}
        self._wired: dict[tuple[str, str], Connection] = {}  # input -> its wire, O(1) checks
        #: ``(start, stop)`` of the default experiment a system description gave (set by
        #: the SSP reader of the FMU components), or None
        self.default_experiment: tuple[float, float | None] | None = None
        for b in blocks:
            self.add(b)

    # -- construction -------------------------------------------------------------------------
    def add(self, block: Block) -> Block:
        """Add a block and return it."""
        if not isinstance(block, Block):
            raise ParameterError(f"`block` must be a Block; got {type(block).__name__}.")
        if block.name in self.blocks:
            raise WiringError(f"a block named {block.name!r} is already in the diagram.")
        self.blocks[block.name] = block
        return block

    def _split(self, ref: str, param: str) -> tuple[str, str]:
        name, dot, port = ref.partition(".") if isinstance(ref, str) else ("", "", "")
        if not (name and dot and port):
            raise WiringError(f"`{param}` must be 'block.port'; got {ref!r} (the block is the "
                              f"part before the first dot, the port the rest).")
        if name not in self.blocks:
            raise WiringError(f"`{param}`: unknown block {name!r} in {ref!r}"
                              f"{did_you_mean(name, self.blocks)}.")
        return name, port

    def connect(self, src: str, dst: str, *,
                transform: Callable[[np.ndarray], np.ndarray] | None = None) -> Connection:
        """Connect output ``src`` ('block.port') to input ``dst`` ('block.port').

        A port may also be named by a signal name: the component labels of a block
        (``port_labels``) and a python-control system's input and output names
        (``StateSpace`` and ``NonlinearIOBlock``, default names ``u[i]`` / ``y[i]`` too,
        and ``u`` / ``y`` for all of them). A source signal that is some components of
        its port connects those components (selected on the wire); an input signal must
        be its whole port.

        ``transform``, a function of the source's array returning the target's (of the
        same shape, e.g. a unit conversion ``lambda v: 1e-3 * v``), is applied on the
        wire each time the master passes the value: the connection stays one wire,
        with no block and no delay under either scheme.
        """
        if transform is not None and not callable(transform):
            raise ParameterError(f"`transform` must be a callable or None; got "
                                 f"{type(transform).__name__}.")
        sname, sport = self._split(src, "src")
        dname, dport = self._split(dst, "dst")
        sb, db = self.blocks[sname], self.blocks[dname]
        pick: list[int] | None = None  # the source components a signal name selects
        if sport not in sb.outputs and (hit := _signal(sb, sport, "output")) is not None:
            sport, pick = hit
        if sport not in sb.outputs:
            raise WiringError(f"`src`: block {sname!r} has no output port {sport!r}"
                              f"{did_you_mean(sport, sb.outputs)}; outputs: {sorted(sb.outputs)}.")
        if dport not in db.inputs and (hit := _signal(db, dport, "input")) is not None:
            whole = list(range(int(np.prod(port_shape(db.inputs[hit[0]])))))
            if hit[1] != whole:
                raise WiringError(f"`dst`: {dport!r} is component(s) {hit[1]} of input port "
                                  f"{hit[0]!r} of block {dname!r}; an input is connected "
                                  f"whole (gather the signals with a Mux into "
                                  f"{dname + '.' + hit[0]!r}).")
            dport = hit[0]
        if dport not in db.inputs:
            raise WiringError(f"`dst`: block {dname!r} has no input port {dport!r}"
                              f"{did_you_mean(dport, db.inputs)}; inputs: {sorted(db.inputs)}.")
        if pick is not None:
            size = int(np.prod(port_shape(sb.outputs[sport])))
            if pick == list(range(size)):
                pick = None  # the signal name is the whole port
            else:
                transform = _Pick(pick, transform)
        if pick is not None:
            if port_shape(db.inputs[dport]) != (len(pick),):
                raise WiringError(f"size mismatch on {src} -> {dst}: the signal has size "
                                  f"{len(pick)}, input expects {db.inputs[dport]}.")
        elif port_shape(sb.outputs[sport]) != port_shape(db.inputs[dport]):
            o, i = sb.outputs[sport], db.inputs[dport]
            kind = "size" if isinstance(o, int) and isinstance(i, int) else "shape"
            raise WiringError(f"size mismatch on {src} -> {dst}: output has {kind} {o}, "
                              f"input expects {i}.")
        s_clock, d_clock = sport in sb.clock_outputs, dport in db.clock_inputs
        if s_clock != d_clock or (s_clock and transform is not None):
            what = "a clock output" if s_clock else "a value output"
            raise WiringError(f"{src} -> {dst}: {what} connects "
                              f"{'only to a clock input' if s_clock else 'to a value input'}; "
                              f"{dst} is {'a clock' if d_clock else 'a value'} input (clock "
                              f"ports carry ticks, not values"
                              + (", and no transform" if s_clock and d_clock else "") + ").")
        old = self._wired.get((dname, dport))
        if old is not None:
            raise WiringError(f"input {dst} is already connected (from {old.src}.{old.src_port}).")
        if (dname, dport) in self.fixed_inputs:
            raise WiringError(f"input {dst} already has a fixed value; it cannot also be "
                              f"connected.")
        conn = Connection(sname, sport, dname, dport, transform)
        self.connections.append(conn)
        self._wired[(dname, dport)] = conn
        return conn

    def set_input(self, dst: str, value) -> None:
        """Give an unconnected input ``dst`` ('block.port') a constant value."""
        dname, dport = self._split(dst, "dst")
        db = self.blocks[dname]
        if dport not in db.inputs and (hit := _signal(db, dport, "input")) is not None and \
                hit[1] == list(range(int(np.prod(port_shape(db.inputs[hit[0]]))))):
            dport = hit[0]  # a signal name that is the whole port
        if dport not in db.inputs:
            raise WiringError(f"`dst`: block {dname!r} has no input port {dport!r}"
                              f"{did_you_mean(dport, db.inputs)}.")
        # a port of objects (an FMU's String/Binary) keeps them; others are floats
        kind = object if getattr(db.u.get(dport), "dtype", None) == np.dtype(object) else float
        arr = np.atleast_1d(np.asarray(value, dtype=kind))
        shape = port_shape(db.inputs[dport])
        if arr.shape != shape:
            raise WiringError(f"size mismatch for fixed input {dst}: expected shape "
                              f"{shape}, got {arr.shape}.")
        if (dname, dport) in self._wired:
            raise WiringError(f"input {dst} is connected; it cannot also have a fixed value.")
        self.fixed_inputs[(dname, dport)] = arr

    # -- display ------------------------------------------------------------------------------
    def draw(self, path: str | Path | None = None) -> Figure:
        """Draw the diagram: blocks with their ports, and the wires (loop-closing ones in
        red, beneath). Saved to ``path`` (``.svg``, ``.png`` or ``.pdf``) when given;
        returns the matplotlib figure, which is not registered with pyplot (nothing to
        close). See :func:`~automaton.display.draw_diagram`."""
        from .display import draw_diagram

        return draw_diagram(self, path)

    def _repr_svg_(self) -> str:
        from .display import diagram_svg

        return diagram_svg(self)

    def _repr_html_(self) -> str:
        from .display import diagram_html

        return diagram_html(self)

    # -- analysis -----------------------------------------------------------------------------
    def feedthrough_graph(self) -> nx.DiGraph:
        """The networkx DiGraph whose edges are the connections into feedthrough blocks."""
        import networkx as nx

        g = nx.DiGraph()
        g.add_nodes_from(self.blocks)
        g.add_edges_from((a, b) for a, bs in self._feedthrough_edges().items() for b in bs)
        return g

    def _feedthrough_edges(self) -> dict[str, list[str]]:
        succ: dict[str, list[str]] = {n: [] for n in self.blocks}
        for c in self.connections:
            if self.blocks[c.dst].feedthrough and c.dst not in succ[c.src]:
                succ[c.src].append(c.dst)
        return succ

    def build(self, *, allow_loops: bool = False) -> list[str]:
        """Validate the wiring and return the evaluation order (block names).

        Parameters
        ----------
        allow_loops : bool
            Accept algebraic loops (the Jacobi scheme breaks them with a
            one-step delay); the order then is the declaration order.

        Raises
        ------
        WiringError
            For an unconnected input.
        AlgebraicLoopError
            For a cycle of feedthrough connections; ``cycle`` names its blocks.
        """
        for name, b in self.blocks.items():
            for p in b.inputs:
                if (name, p) not in self._wired and (name, p) not in self.fixed_inputs \
                        and p not in b.optional_inputs:
                    raise WiringError(f"input {name}.{p} is not connected; connect it or give "
                                      f"it a value with set_input({name + '.' + p!r}, value).")
        if allow_loops:
            return list(self.blocks)
        succ = self._feedthrough_edges()
        # Kahn's algorithm, the earliest declared ready block first
        order: list[str] = kahn(list(self.blocks), succ,
                                {n: i for i, n in enumerate(self.blocks)})
        if len(order) == len(self.blocks):
            return order
        done = set(order)
        names = _cycle(succ, [n for n in self.blocks if n not in done])
        raise AlgebraicLoopError("algebraic loop through the feedthrough blocks "
                                 + " -> ".join(names + [names[0]])
                                 + "; break it with a block without feedthrough (e.g. "
                                   "hycosim.automaton.UnitDelay on the feedback path) or use "
                                   "scheme='jacobi'.", names)


class _Pick:
    """A wire's transform that selects components of the source (a signal name), then
    applies the user's transform, if any."""

    __slots__ = ("index", "then")

    def __init__(self, index: list[int], then: Callable[[np.ndarray], np.ndarray] | None):
        self.index, self.then = np.asarray(index), then

    def __call__(self, v: np.ndarray) -> np.ndarray:
        w = np.asarray(v).reshape(-1)[self.index]
        return w if self.then is None else self.then(w)

    def __repr__(self) -> str:
        return f"components {self.index.tolist()}" + ("" if self.then is None else
                                                      f" then {self.then!r}")


def _signal_table(block: Block, kind: str) -> dict[str, tuple[str, list[int]]]:
    """Signal names of a block's ports of ``kind`` ('input' or 'output'): name ->
    (port, component indices). They come from ``port_labels`` and, for the python-control
    wrappers, from their system's input and output names, default ones (``u[0]``,
    ``y[1]``) included; a vector's base name (``u`` for ``u[0]``, ``u[1]``) names its
    components together, as python-control's own ``interconnect`` reads it."""
    from .blocks import NonlinearIOBlock, StateSpace

    ports = block.inputs if kind == "input" else block.outputs
    named: dict[str, list[str]] = {p: list(v) for p, v in
                                   (getattr(block, "port_labels", None) or {}).items()
                                   if p in ports}
    if isinstance(block, (StateSpace, NonlinearIOBlock)):
        port, attr = ("in", "input_labels") if kind == "input" else ("out", "output_labels")
        named[port] = [str(n) for n in getattr(block.sys, attr, [])]
    table: dict[str, tuple[str, list[int]]] = {}
    for port, labels in named.items():
        groups: dict[str, list[int]] = {}
        for i, label in enumerate(labels):
            table.setdefault(label, (port, [i]))
            base, bracket, _ = label.partition("[")
            if bracket and base:
                groups.setdefault(base, []).append(i)
        for base, idx in groups.items():
            table.setdefault(base, (port, idx))
    return table


def _signal(block: Block, name: str, kind: str) -> tuple[str, list[int]] | None:
    """(port, component indices) of signal ``name`` of ``block``, or None."""
    return _signal_table(block, kind).get(name)


def _cycle(succ: dict[str, list[str]], nodes: list[str]) -> list[str]:
    """A cycle among ``nodes``, the blocks Kahn's algorithm could not order.

    Each of them has a predecessor among them (one outside would have been
    ordered), so walking back along predecessors must come round to a block
    already seen; the blocks from there on, reversed, are a cycle in wiring order.
    """
    inside = set(nodes)
    pred: dict[str, list[str]] = {n: [] for n in nodes}
    for a, bs in succ.items():
        if a in inside:
            for b in bs:
                if b in inside:
                    pred[b].append(a)
    walk: list[str] = []
    seen: dict[str, int] = {}
    n = nodes[0]
    while n not in seen:
        seen[n] = len(walk)
        walk.append(n)
        n = pred[n][0]
    cyc = walk[seen[n]:][::-1]
    k = min(range(len(cyc)), key=lambda i: nodes.index(cyc[i]))  # start at the first declared
    return cyc[k:] + cyc[:k]
