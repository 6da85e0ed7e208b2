"""python-control signal names connect: a StateSpace's input and output names (and the
default ``u[i]`` / ``y[i]``, ``u`` / ``y`` for all of them) are names of its ports'
components in ``Diagram.connect`` and ``set_input``; a source signal that is part of its port
connects those components, an input signal must be its whole port."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hycosim.automaton import Diagram, Gain, Master, StateSpace, WiringError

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
