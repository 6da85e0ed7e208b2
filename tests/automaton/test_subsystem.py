"""hycosim.automaton.Subsystem: a diagram stepped as one block, against a plain Master run of
the same blocks in one flat diagram (the Subsystem runs the master's own passes, so the
numbers must be equal, not close), with multirate inner blocks, a hybrid automaton
that jumps in its output pass, repeated output calls, rollback and the error paths."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import (
    Block,
    Diagram,
    Edge,
    Gain,
    HybridAutomaton,
    Master,
    Mode,
    ODEBlock,
    ParameterError,
    SimulationError,
    Subsystem,
    Sum,
    Table,
    UnitDelay,
    WiringError,
    ZeroOrderHold,
)

DT = 0.01
N = 120
TIMES = np.linspace(0.0, N * DT, 13)
VALUES = 0.6 * np.sin(np.arange(13.0))  # crosses the switch's thresholds several times


def _switch() -> HybridAutomaton:
    """Sampled at 2 DT, feedthrough: it jumps in its output pass on its input."""
    modes = [Mode("A", update=lambda t, x, u, h: x + h * u["v"],
                  output=lambda t, x, u: {"y": x + u["v"]}),
             Mode("B", update=lambda t, x, u, h: 0.9 * x,
                  output=lambda t, x, u: {"y": -x})]
    edges = [Edge("A", "B", lambda t, x, u: u["v"][0] - 0.3),
             Edge("B", "A", lambda t, x, u: u["v"][0] + 0.1, direction=-1)]
    return HybridAutomaton("sw", modes, edges, "A", [0.0], inputs={"v": 1}, outputs={"y": 1},
                           feedthrough=True, period=2 * DT)


def _blocks() -> Diagram:
    """The inner diagram, with its free inputs g.in and ode.in: a gain, an ODE (every
    step), a hold at 3 DT, the switch at 2 DT, a sum and a delay at 2 DT."""
    ode = ODEBlock("ode", lambda t, x, u: -x + u["in"], [0.5], {"in": 1})
    d = Diagram([Gain("g", 2.0), ode, ZeroOrderHold("hold", 1, 3 * DT), _switch(),
                 Sum("sum", 1), UnitDelay("z", 1, period=2 * DT)])
    for src, dst in (("g.out", "hold.in"), ("hold.out", "sw.v"), ("ode.y", "sum.in0"),
                     ("sw.y", "sum.in1"), ("sum.out", "z.in")):
        d.connect(src, dst)
    return d


def _sub() -> Subsystem:
    return Subsystem("sub", _blocks(), inputs={"u": ["g.in", "ode.in"]},
                     outputs={"s": "sum.out", "z": "z.out"}, step=DT)


def _flat(hold: float | None = None) -> Master:
    d = _blocks()
    d.add(Table("src", TIMES, VALUES))
    src = "src.out"
    if hold is not None:  # the outer master's zero-order hold of the Subsystem's input
        d.add(ZeroOrderHold("zoh", 1, hold))
        d.connect("src.out", "zoh.in")
        src = "zoh.out"
    d.connect(src, "g.in")
    d.connect(src, "ode.in")
    return Master(d, DT, record={"s": "sum.out", "z": "z.out"})


def _outer(step: float) -> Master:
    d = Diagram([Table("src", TIMES, VALUES), _sub()])
    d.connect("src.out", "sub.u")
    return Master(d, step, record={"s": "sub.s", "z": "sub.z"})


def _u(k: int) -> np.ndarray:
    return np.array([np.interp(k * DT, TIMES, VALUES)])


def test_in_a_master_the_subsystem_equals_the_flat_diagram():
    want = _flat().run(N * DT)
    got = _outer(DT).run(N * DT)
    assert len(want.jumps) >= 4  # the switch jumps both ways: the passes' order matters
    for key in ("s", "z"):
        np.testing.assert_array_equal(got[key], want[key])


def test_a_longer_outer_step_runs_whole_inner_steps_with_the_input_held():
    want = _flat(hold=4 * DT).run(N * DT)
    got = _outer(4 * DT).run(N * DT)
    for key in ("s", "z"):
        np.testing.assert_array_equal(got[key], want[key][::4])


def test_repeated_outputs_with_new_inputs_equal_one_pass_with_the_last_inputs():
    """An importer's iteration: a wrong input first (the switch jumps on it), then the
    right one, twice; or only do_step with the right one. Each must give the outputs and
    jumps of a Subsystem that only ever saw the right inputs."""
    ref, it, late = _sub(), _sub(), _sub()
    for b in (ref, it, late):
        b.initialize(0.0)
    jumped = differed = 0
    for k in range(N):
        t = k * DT
        ref.u["u"] = _u(k)
        ref.output(t)
        sw = it.diagram.blocks["sw"]
        before = sw.jump_count
        it.u["u"] = -_u(k) + 0.5
        it.output(t)
        wrong = it.y["s"].copy()
        jumped += sw.jump_count != before
        it.u["u"] = _u(k)
        it.output(t)
        it.output(t)  # unchanged inputs: nothing recomputed
        differed += not np.array_equal(wrong, ref.y["s"])
        for key in ("s", "z"):
            np.testing.assert_array_equal(it.y[key], ref.y[key])
        assert sw.jumps == ref.diagram.blocks["sw"].jumps
        late.u["u"] = -_u(k)  # outputs from other inputs, then stepped with the right ones
        late.output(t)
        late.u["u"] = _u(k)
        for b in (ref, it, late):
            b.do_step(t, DT)
    # the wrong inputs did change the outputs and move the switch: the rollback was needed
    assert jumped >= 4 and differed >= 5
    for key in ("s", "z"):
        late.output(N * DT)
        ref.output(N * DT)
        np.testing.assert_array_equal(late.y[key], ref.y[key])
    assert late.diagram.blocks["sw"].jumps == ref.diagram.blocks["sw"].jumps


def _drive(sub: Subsystem, ks: range) -> list[np.ndarray]:
    out = []
    for k in ks:
        sub.u["u"] = _u(k)
        sub.output(k * DT)
        out.append(np.concatenate([sub.y["s"], sub.y["z"]]))
        sub.do_step(k * DT, DT)
    return out


def test_get_state_set_state_rolls_the_inner_diagram_back():
    sub = _sub()
    assert sub.supports_rollback and not sub.stateless
    sub.initialize(0.0)
    _drive(sub, range(37))
    sub.u["u"] = _u(37)
    sub.output(37 * DT)  # a state taken after the output pass is the one before it
    state = sub.get_state()
    first = _drive(sub, range(37, 80))
    sub.set_state(state)
    again = _drive(sub, range(37, 80))
    np.testing.assert_array_equal(np.array(first), np.array(again))
    ref = _sub()
    ref.initialize(0.0)
    np.testing.assert_array_equal(np.array(_drive(ref, range(80))[37:]), np.array(first))


def test_feedthrough_is_declared_from_the_inner_wiring():
    assert _sub().feedthrough  # u -> g -> hold -> sw -> sum, all feedthrough
    assert not Subsystem("s", _blocks(), inputs={"u": ["g.in", "ode.in"]},
                         outputs={"z": "z.out"}, step=DT).feedthrough
    d = Diagram([Gain("g", 1.0), ODEBlock("ode", lambda t, x, u: u["in"], [0.0], {"in": 1})])
    d.connect("g.out", "ode.in")
    assert not Subsystem("s", d, inputs={"u": "g.in"}, outputs={"y": "ode.y"},
                         step=DT).feedthrough
    assert Subsystem("s", d, inputs={"u": "g.in"}, outputs={"y": "g.out"}, step=DT).feedthrough


def test_the_callers_diagram_is_left_as_it_was():
    d = _blocks()
    Subsystem("s", d, inputs={"u": ["g.in", "ode.in"]}, outputs={"y": "z.out"}, step=DT)
    assert d.fixed_inputs == {}
    with pytest.raises(WiringError, match="input g.in is not connected"):
        d.build()


class _NoRollback(Block):
    """A stateful block without get_state/set_state, whose output counts its calls."""

    def __init__(self):
        super().__init__("nr", {"in": 1}, {"out": 1}, feedthrough=True)
        self.calls = 0

    def output(self, t):
        self.calls += 1
        self.y["out"] = self.u["in"] + self.calls


class _Fails(Block):
    def __init__(self):
        super().__init__("bad", {"in": 1}, {"out": 1}, feedthrough=True)

    def output(self, t):
        if t > 0.015:
            raise KeyError("boom")
        self.y["out"] = self.u["in"]


def test_errors():
    d = _blocks()
    good = {"inputs": {"u": ["g.in", "ode.in"]}, "outputs": {"s": "sum.out"}, "step": DT}
    with pytest.raises(ParameterError, match="`diagram` must be a Diagram; got dict"):
        Subsystem("s", {}, **good)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="`step` must be a positive number; got 0"):
        Subsystem("s", d, **{**good, "step": 0})
    with pytest.raises(ParameterError, match="`inputs` must be a mapping .* got list"):
        Subsystem("s", d, **{**good, "inputs": ["g.in"]})
    with pytest.raises(WiringError, match=r"`inputs\['u'\]`: unknown block 'gg'"):
        Subsystem("s", d, **{**good, "inputs": {"u": ["gg.in", "ode.in"]}})
    with pytest.raises(WiringError, match=r"block 'g' has no input 'x'; inputs: \['in'\]"):
        Subsystem("s", d, **{**good, "inputs": {"u": ["g.x", "ode.in"]}})
    with pytest.raises(WiringError, match=r"hold.in is connected or has a fixed value"):
        Subsystem("s", d, **{**good, "inputs": {"u": ["g.in", "ode.in", "hold.in"]}})
    with pytest.raises(WiringError, match=r"`inputs\['v'\]`: g.in is already exposed"):
        Subsystem("s", d, **{**good, "inputs": {"u": ["g.in", "ode.in"], "v": "g.in"}})
    with pytest.raises(WiringError, match=r"`outputs\['s'\]`: block 'sum' has no output 'y'"):
        Subsystem("s", d, **{**good, "outputs": {"s": "sum.y"}})
    with pytest.raises(WiringError, match="input ode.in is not connected"):
        Subsystem("s", d, **{**good, "inputs": {"u": "g.in"}})
    with pytest.raises(ParameterError, match="`period` must be an integer multiple of the "
                                             "master step 0.003"):
        Subsystem("s", d, **{**good, "step": 0.003})
    wide = Diagram([Gain("a", 1.0, size=2), Gain("b", 1.0)])
    with pytest.raises(WiringError, match=r"b.in has shape \(1,\); the other inputs of 'u' "
                                          r"have \(2,\)"):
        Subsystem("s", wide, inputs={"u": ["a.in", "b.in"]}, outputs={}, step=DT)

    sub = _sub()
    with pytest.raises(SimulationError, match="subsystem 'sub' is not initialized"):
        sub.output(0.0)
    sub.initialize(0.0)
    with pytest.raises(SimulationError, match=r"output at t = 0.02, but its state is at "
                                              r"t = 0.0"):
        sub.output(0.02)
    with pytest.raises(ParameterError, match=r"`h` must be a whole multiple of its step 0.01; "
                                             r"got 0.015"):
        sub.do_step(0.0, 0.015)
    sub.do_step(0.0, 2 * DT)
    with pytest.raises(SimulationError, match=r"do_step at t = 0.01, but its state is at "
                                              r"t = 0.02"):
        sub.do_step(0.01, DT)
    with pytest.raises(ParameterError, match="`state` must be what get_state"):
        sub.set_state(None)

    nr = Subsystem("n", Diagram([_NoRollback()]), inputs={"u": "nr.in"},
                   outputs={"y": "nr.out"}, step=DT)
    assert not nr.supports_rollback
    nr.initialize(0.0)
    nr.output(0.0)
    nr.output(0.0)  # the same inputs: no second pass
    assert nr.diagram.blocks["nr"].calls == 1
    nr.u["u"] = np.ones(1)
    with pytest.raises(SimulationError, match=r"output with new inputs at t = 0.0 needs the "
                                              r"inner blocks rolled back .* 'nr' cannot"):
        nr.output(0.0)
    with pytest.raises(SimulationError, match=r"subsystem 'n' cannot roll back: 'nr' cannot"):
        nr.get_state()

    inner = Diagram([_Fails()])
    d = Diagram([Subsystem("outer", inner, inputs={"u": "bad.in"}, outputs={"y": "bad.out"},
                           step=DT)])
    d.set_input("outer.u", [0.0])
    with pytest.raises(SimulationError, match=r"subsystem 'outer', block 'bad' failed at "
                                              r"t = 0.02 s: KeyError") as err:
        Master(d, DT).run(0.05)
    assert err.value.block == "outer"


def _accumulator(d: Diagram) -> Diagram:
    """z(k+1) = z(k) + 3 x(k), sampled at 2 DT: a step taken twice would add twice."""
    for b in (Gain("g", 3.0), Sum("sum", 1), UnitDelay("z", 1, period=2 * DT)):
        d.add(b)
    d.connect("g.out", "sum.in0")
    d.connect("z.out", "sum.in1")
    d.connect("sum.out", "z.in")
    return d


def test_the_masters_event_location_rolls_a_subsystem_back():
    """A located automaton whose guard reads a clock block (so the master locates its
    crossings, every 0.055 s, off the 0.01 s grid, rolling every block back and redoing
    the step, the Subsystem through get_state/set_state) feeds an accumulator: it must
    equal the same blocks in the flat diagram."""
    def blocks() -> list[Block]:
        clock = ODEBlock("clock", lambda t, x, u: np.ones(1), [0.0])
        saw = HybridAutomaton("saw", [Mode("A")],
                              [Edge("A", "A", lambda t, x, u: u["c"][0] - x[0] - 0.055,
                                    reset=lambda t, x, u: u["c"].copy())], "A", [0.0],
                              inputs={"c": 1}, semantics="located", feedthrough=True)
        return [clock, saw]

    flat = _accumulator(Diagram(blocks()))
    flat.connect("clock.y", "saw.c")
    flat.connect("saw.x", "g.in")
    sub = Subsystem("acc", _accumulator(Diagram()), inputs={"u": "g.in"},
                    outputs={"z": "z.out"}, step=DT, period=2 * DT)
    outer = Diagram([*blocks(), sub])
    outer.connect("clock.y", "saw.c")
    outer.connect("saw.x", "acc.u")
    want = Master(flat, DT, event_location=True, record={"z": "z.out"}).run(N * DT)
    rolled = []
    set_state = sub.set_state
    sub.set_state = lambda s: (rolled.append(s[0]), set_state(s))  # type: ignore[method-assign]
    got = Master(outer, DT, event_location=True, record={"z": "acc.z"}).run(N * DT)
    assert len(want.jumps) == len(got.jumps) >= 20
    assert len(set(rolled)) >= 5  # rolled back at several steps
    np.testing.assert_array_equal(got["z"], want["z"])
    assert np.ptp(got["z"]) > 1.0
