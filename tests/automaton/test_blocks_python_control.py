"""Engine blocks users bring from elsewhere: the unit delay, python-control
systems (transfer functions, NonlinearIOSystem), and the guard-on-input check
of hybrid automata."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hycosim.automaton import (
    AlgebraicLoopError,
    Constant,
    Diagram,
    Edge,
    Gain,
    HybridAutomaton,
    Mode,
    NonlinearIOBlock,
    ODEBlock,
    ParameterError,
    ShapeError,
    StateSpace,
    Step,
    Sum,
    UnitDelay,
    simulate,
)


def test_unit_delay_outputs_the_previous_sample():
    d = Diagram([Step("s", 0.05, [1.0, 2.0]), UnitDelay("z", 2, x0=[-1.0, -3.0])])
    d.connect("s.out", "z.in")
    tr = simulate(d, 0.01, 0.1)
    u, y = tr["s.out"], tr["z.out"]
    assert np.array_equal(y[0], [-1.0, -3.0])
    assert np.array_equal(y[1:], u[:-1])


def test_unit_delay_breaks_an_algebraic_loop_exactly():
    # x_k = 0.5 x_{k-1} + 1 with x_{-1} = 0: x_k = 2 (1 - 0.5^(k+1)).
    def loop(with_delay):
        blocks = [Constant("c", [1.0]), Sum("sum", 1, "++"), Gain("g", 0.5, size=1)]
        if with_delay:
            blocks.append(UnitDelay("z", 1))
        d = Diagram(blocks)
        d.connect("c.out", "sum.in0")
        d.connect("sum.out", "z.in" if with_delay else "g.in")
        if with_delay:
            d.connect("z.out", "g.in")
        d.connect("g.out", "sum.in1")
        return d

    with pytest.raises(AlgebraicLoopError, match=r"automaton\.UnitDelay on the feedback path"):
        loop(False).build()
    x = simulate(loop(True), 1.0, 10.0)["sum.out"][:, 0]
    k = np.arange(11)
    assert np.allclose(x, 2.0 * (1.0 - 0.5 ** (k + 1)), rtol=0, atol=1e-15)


def test_unit_delay_validates_its_arguments():
    with pytest.raises(ParameterError, match=r"`size` must be a positive int; got 0"):
        UnitDelay("z", 0)
    with pytest.raises(ShapeError, match=r"`x0` must be a scalar or have shape \(2,\); got shape"):
        UnitDelay("z", 2, x0=[1.0, 2.0, 3.0])


def test_transfer_function_runs_as_a_state_space_block():
    # 2/(s + 1) under a unit step, exact ZOH: y(t_k) = 2 (1 - exp(-t_k)).
    d = Diagram([Constant("u", [1.0]), StateSpace("g", control.tf([2.0], [1.0, 1.0]))])
    d.connect("u.out", "g.in")
    tr = simulate(d, 0.1, 2.0)
    assert np.allclose(tr["g.out"][:, 0], 2.0 * (1.0 - np.exp(-tr.t)), rtol=0, atol=1e-12)
    # A discrete one, 1/(z - 0.5) at dt = 0.1: y_k = 2 (1 - 0.5^k) under a unit step.
    d = Diagram([Constant("u", [1.0]), StateSpace("g", control.tf([1.0], [1.0, -0.5], dt=0.1))])
    d.connect("u.out", "g.in")
    tr = simulate(d, 0.1, 1.0)
    assert np.allclose(tr["g.out"][:, 0], 2.0 * (1.0 - 0.5 ** np.arange(11)), rtol=0,
                       atol=1e-14)


def test_state_space_refuses_what_it_cannot_realise():
    frd = control.frd([1.0, 0.5], [1.0, 2.0])
    with pytest.raises(ParameterError, match=r"`sys`: the FrequencyResponseData cannot be "
                                             r"converted"):
        StateSpace("g", frd)
    with pytest.raises(ParameterError, match=r"`sys` must be a python-control LTI system.*"
                                             r"got NonlinearIOSystem.*use NonlinearIOBlock"):
        StateSpace("g", control.nlsys(lambda t, x, u, p: -x, states=1, inputs=1))


def test_nonlinear_io_system_runs_with_rk4_substeps():
    # x' = -x + u, y = 3 x + u (feedthrough), u = 1: x = 1 - exp(-t).
    sys = control.nlsys(lambda t, x, u, p: -x + u, lambda t, x, u, p: 3 * x + u,
                        states=1, inputs=1, outputs=1)
    blk = NonlinearIOBlock("n", sys, substeps=5)
    assert blk.feedthrough
    d = Diagram([Constant("u", [1.0]), blk])
    d.connect("u.out", "n.in")
    tr = simulate(d, 0.05, 3.0)
    x = 1.0 - np.exp(-tr.t)
    # RK4 with h = 0.01: global error ~ h^4 / 120 * t.
    assert np.allclose(tr["n.out"][:, 0], 3 * x + 1.0, rtol=0, atol=1e-9)


def test_nonlinear_io_system_matches_an_ode_block_and_steps_discretely():
    def f(t, x, u, p):
        return np.array([x[1], -p["k"] * np.sin(x[0]) + u[0]])

    sys = control.nlsys(f, None, states=2, inputs=1, params={"k": 9.81})
    nl = NonlinearIOBlock("n", sys, x0=[1.0, 0.0], substeps=3)
    assert not nl.feedthrough  # no output function: the output is the state
    ode = ODEBlock("o", lambda t, x, u: f(t, x, u["in"], {"k": 9.81}), [1.0, 0.0], {"in": 1},
                   substeps=3)
    d = Diagram([Constant("u", [0.2]), nl, ode])
    d.connect("u.out", "n.in")
    d.connect("u.out", "o.in")
    tr = simulate(d, 0.01, 2.0)
    assert np.array_equal(tr["n.out"], tr["o.y"])
    # x[k+1] = 0.5 x[k] + u with dt = 0.1: x_k = 2 (1 - 0.5^k) for u = 1.
    dsys = control.nlsys(lambda t, x, u, p: 0.5 * x + u, None, states=1, inputs=1, dt=0.1)
    d = Diagram([Constant("u", [1.0]), NonlinearIOBlock("n", dsys)])
    d.connect("u.out", "n.in")
    tr = simulate(d, 0.1, 1.0)
    assert np.allclose(tr["n.out"][:, 0], 2.0 * (1.0 - 0.5 ** np.arange(11)), rtol=0, atol=1e-15)


def test_nonlinear_io_block_validates_its_arguments():
    with pytest.raises(ParameterError, match=r"`sys` must be a control.NonlinearIOSystem; got "
                                             r"str"):
        NonlinearIOBlock("n", "plant")
    sys = control.nlsys(lambda t, x, u, p: -x, states=2, inputs=1)
    with pytest.raises(ShapeError, match=r"`x0` must have shape \(2,\); got shape \(3,\)"):
        NonlinearIOBlock("n", sys, x0=[1.0, 2.0, 3.0])
    dsys = control.nlsys(lambda t, x, u, p: x, states=1, inputs=1, dt=True)
    with pytest.raises(ParameterError, match=r"unspecified sample time \(dt=True\)"):
        NonlinearIOBlock("n", dsys)


def _switch(feedthrough):
    modes = [Mode("LO", output=lambda t, x, u: np.zeros(1)),
             Mode("HI", output=lambda t, x, u: np.ones(1))]
    edges = [Edge("LO", "HI", lambda t, x, u: u["T"][0] - 0.5)]
    return HybridAutomaton("sw", modes, edges, "LO", inputs={"T": 1}, outputs={"y": 1},
                           feedthrough=feedthrough)


def test_guard_reading_an_input_without_feedthrough_is_an_error():
    with pytest.raises(ParameterError, match=r"automaton 'sw': the guard of edge 'LO->HI' reads "
                                             r"the input\(s\) \['T'\].*feedthrough=True"):
        _switch(False)
    # With feedthrough the switch sees the step at the instant it happens.
    d = Diagram([Step("s", 0.3, [1.0]), _switch(True)])
    d.connect("s.out", "sw.T")
    tr = simulate(d, 0.1, 1.0)
    assert np.array_equal(tr["sw.y"][:, 0], (tr.t >= 0.3 - 1e-12).astype(float))


def test_guard_on_the_state_only_needs_no_feedthrough():
    modes = [Mode("A", flow=lambda t, x, u: u["r"]), Mode("B", flow=lambda t, x, u: -u["r"])]
    h = HybridAutomaton("h", modes, [Edge("A", "B", lambda t, x, u: x[0] - 1.0)], "A", [0.0],
                        inputs={"r": 1})
    assert not h.feedthrough
