"""Diagrams: blocks and ports named in every wiring error, sizes, algebraic loops and the
execution order, and named signals and their components."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hycosim.automaton import (
    AlgebraicLoopError,
    Constant,
    Diagram,
    Gain,
    Master,
    StateSpace,
    Sum,
    WiringError,
    simulate,
)

from tests.automaton.engine_blocks import chain


# -- wiring errors ------------------------------------------------------------------------------
def test_unknown_block_and_port_are_named():
    d = chain(1)
    with pytest.raises(WiringError, match=r"unknown block 'gg0'.*did you mean 'g0'"):
        d.connect("c.out", "gg0.in")
    with pytest.raises(WiringError, match=r"block 'c' has no output port 'ou'.*did you mean 'out'"):
        d.connect("c.ou", "g0.in")
    with pytest.raises(WiringError, match=r"block 'g0' has no input port 'inn'"):
        d.connect("c.out", "g0.inn")
    with pytest.raises(WiringError, match=r"`src` must be 'block.port'; got 'c'"):
        d.connect("c", "g0.in")


def test_size_mismatch_names_both_sizes():
    d = Diagram([Constant("c", [1.0, 2.0]), Gain("g", 1.0, size=3)])
    with pytest.raises(WiringError, match=r"size mismatch on c.out -> g.in: output has size 2, "
                                          r"input expects 3"):
        d.connect("c.out", "g.in")


def test_unconnected_input_and_double_connection():
    d = Diagram([Constant("c", [1.0]), Gain("g", 1.0, size=1)])
    with pytest.raises(WiringError, match=r"input g.in is not connected"):
        d.build()
    d.connect("c.out", "g.in")
    with pytest.raises(WiringError, match=r"input g.in is already connected"):
        d.connect("c.out", "g.in")
    with pytest.raises(WiringError, match=r"a block named 'g' is already"):
        d.add(Gain("g", 1.0, size=1))


def test_algebraic_loop_names_the_cycle():
    d = Diagram([Sum("s", 1, "+-"), Gain("k", 2.0, size=1), Constant("r", [1.0])])
    d.connect("r.out", "s.in0")
    d.connect("s.out", "k.in")
    d.connect("k.out", "s.in1")
    with pytest.raises(AlgebraicLoopError, match=r"algebraic loop .*(s -> k -> s|k -> s -> k)") \
            as err:
        d.build()
    assert set(err.value.cycle) == {"s", "k"}
    # Jacobi delays every wire by one exchange (inputs start at zero):
    # s_k = r - k_{k-1}, k_k = 2 s_{k-1} for k >= 1, with s_0 = k_0 = 0.
    tr = simulate(d, 0.1, 0.5, scheme="jacobi")
    s, k = [0.0], [0.0]
    for _ in range(5):
        s, k = s + [1.0 - k[-1]], k + [2.0 * s[-1]]
    assert np.array_equal(tr["s.out"][:, 0], s) and np.array_equal(tr["k.out"][:, 0], k)


def test_order_and_cycles_agree_with_networkx():
    """The evaluation order is networkx's lexicographic topological sort (declaration
    order breaking ties), and a reported loop is a real cycle of feedthrough wires."""
    import networkx as nx

    rng = np.random.default_rng(5)
    for trial in range(40):
        n = int(rng.integers(2, 12))
        d = Diagram([Sum(f"b{i}", 1, "+" * n) for i in range(n)])
        used = set()
        for _ in range(int(rng.integers(1, 3 * n))):
            i, j = (int(v) for v in rng.integers(0, n, 2))
            port = int(rng.integers(0, n))
            if (j, port) in used or (trial % 2 == 0 and i >= j):  # even trials: acyclic
                continue
            used.add((j, port))
            d.connect(f"b{i}.out", f"b{j}.in{port}")
        for j in range(n):
            for port in range(n):
                if (j, port) not in used:
                    d.set_input(f"b{j}.in{port}", [0.0])
        g = d.feedthrough_graph()
        try:
            order = d.build()
        except AlgebraicLoopError as exc:
            cyc = exc.cycle
            assert all(g.has_edge(a, b) for a, b in zip(cyc, cyc[1:] + cyc[:1], strict=True))
            continue
        index = {name: k for k, name in enumerate(d.blocks)}
        assert order == list(nx.lexicographical_topological_sort(g, key=index.__getitem__))

CART = control.ss([[0.0, 1.0], [0.0, -0.5]], [[0.0], [1.0]], np.eye(2), np.zeros((2, 1)),
                  inputs=["force"], outputs=["pos", "vel"], name="cart")


def test_named_signals_connect_and_select_their_components():
    d = Diagram([StateSpace("cart", CART, x0=[1.0, 0.0]), Gain("kp", [[-2.0]]),
                 Gain("kd", [[-1.0]]), Gain("sum", [[1.0, 1.0]])])
    d.connect("cart.pos", "kp.in")             # component 0 of port out
    d.connect("cart.vel", "kd.in")             # component 1
    from hycosim.automaton import Mux

    d.add(Mux("mux", [1, 1]))
    d.connect("kp.out", "mux.in0")
    d.connect("kd.out", "mux.in1")
    d.connect("mux.out", "sum.in")
    d.connect("sum.out", "cart.force")          # the whole input port, by its name
    tr = Master(d, 0.01).run(5.0)
    # the same loop wired by port names, with the selection in a gain matrix
    e = Diagram([StateSpace("cart", CART, x0=[1.0, 0.0]), Gain("k", [[-2.0, -1.0]])])
    e.connect("cart.out", "k.in")
    e.connect("k.out", "cart.in")
    ref = Master(e, 0.01).run(5.0)
    assert np.max(np.abs(tr["cart.out"] - ref["cart.out"])) < 1e-12
    assert tr.labels["cart.out"] == ["cart.pos", "cart.vel"]  # the trace names them too


def test_default_names_u_and_y_name_the_whole_ports():
    sys = control.ss([[-1.0]], [[1.0, 2.0]], [[1.0], [3.0]], np.zeros((2, 2)))
    d = Diagram([StateSpace("p", sys), Gain("g", np.eye(2))])
    d.connect("p.y", "g.in")
    d.connect("g.out", "p.u")
    assert [(c.src_port, c.dst_port, c.transform) for c in d.connections] == \
        [("out", "in", None), ("out", "in", None)]
    d2 = Diagram([StateSpace("p", sys), Gain("g", [[1.0]])])
    d2.connect("p.y[1]", "g.in")
    (c,) = d2.connections
    assert c.src_port == "out" and np.array_equal(c.transform(np.array([5.0, 7.0])), [7.0])
    d2.set_input("p.u", [0.0, 1.0])
    assert ("p", "in") in d2.fixed_inputs


def test_part_of_an_input_and_a_wrong_size_are_refused():
    sys = control.ss([[-1.0]], [[1.0, 2.0]], [[1.0]], [[0.0, 0.0]], inputs=["a", "b"])
    d = Diagram([StateSpace("p", sys), Gain("g", [[1.0]])])
    with pytest.raises(WiringError, match=r"'a' is component\(s\) \[0\] of input port 'in'"):
        d.connect("g.out", "p.a")
    d3 = Diagram([StateSpace("c", CART), Gain("g2", np.eye(2))])
    with pytest.raises(WiringError, match=r"the signal has size 1, input expects 2"):
        d3.connect("c.pos", "g2.in")
    with pytest.raises(WiringError, match=r"has no output port 'speed'"):
        d3.connect("c.speed", "g2.in")
