"""The engine: diagrams, master, generic blocks, traces."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from hycosim.automaton import (
    AlgebraicLoopError,
    Block,
    Constant,
    Diagram,
    Gain,
    Master,
    ODEBlock,
    ParameterError,
    Recorder,
    SimulationError,
    StateSpace,
    Step,
    Sum,
    Table,
    Trace,
    WiringError,
    ZeroOrderHold,
    simulate,
)


class Clock(Block):
    """Records the times it is called with (output and step), no outputs needed."""

    def __init__(self, name, period=None):
        super().__init__(name, outputs={"out": 1}, period=period)
        self.out_t, self.step_t, self.step_h = [], [], []

    def output(self, t):
        self.out_t.append(t)
        self.y["out"] = np.array([t])

    def do_step(self, t, h):
        self.step_t.append(t)
        self.step_h.append(h)


class Boom(Block):
    def __init__(self, name, t_fail):
        super().__init__(name, outputs={"out": 1})
        self.t_fail = t_fail

    def do_step(self, t, h):
        if t >= self.t_fail:
            raise FloatingPointError("deliberate failure")


def chain(n=3, feedthrough=True):
    d = Diagram([Constant("c", [2.0])] + [Gain(f"g{i}", 3.0, size=1) for i in range(n)])
    prev = "c"
    for i in range(n):
        d.connect(f"{prev}.out", f"g{i}.in")
        prev = f"g{i}"
    return d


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


def test_bad_step_and_stop_time():
    d = chain(1)
    with pytest.raises(ParameterError, match=r"`step` must be a positive number; got 0"):
        Master(d, 0.0)
    with pytest.raises(ParameterError, match=r"`step` must be a positive number; got -1"):
        Master(d, -1)
    with pytest.raises(ParameterError, match=r"`t_stop` must be a finite time after t0 = 1.0; "
                                             r"got 0.5"):
        Master(d, 0.1, t0=1.0).run(0.5)
    with pytest.raises(ParameterError, match=r"`scheme` must be one of"):
        Master(d, 0.1, scheme="gauss")
    with pytest.raises(ParameterError, match=r"`period` must be an integer multiple"):
        Master(Diagram([Clock("c", period=0.015)]), 0.01)


def test_block_port_validation():
    with pytest.raises(ParameterError, match=r"`inputs` port 'u' must have a positive int size "
                                             r"or a shape tuple of positive ints; got 0"):
        Block("b", {"u": 0})
    with pytest.raises(ParameterError, match=r"`outputs` port 'y' .* got \(4, 0\)"):
        Block("b", outputs={"y": (4, 0)})
    with pytest.raises(ParameterError, match=r"`name` must be a non-empty str without dots"):
        Block("a.b")


def test_output_of_wrong_shape_is_reported():
    class Bad(Block):
        def __init__(self):
            super().__init__("bad", outputs={"out": 2})

        def output(self, t):
            self.y["out"] = np.zeros(3)

    with pytest.raises(SimulationError, match=r"block 'bad' set output 'out' with shape \(3,\); "
                                              r"its port declares \(2,\)"):
        simulate(Diagram([Bad()]), 0.1, 1.0)


# -- master semantics ---------------------------------------------------------------------------
def test_gauss_seidel_chain_has_no_delay():
    tr = simulate(chain(3), 0.1, 0.5)
    assert np.all(tr["g2.out"] == 54.0)
    assert len(tr) == 6


def test_fixed_input_value():
    d = Diagram([Gain("g", 2.0, size=2)])
    d.set_input("g.in", [1.0, -1.0])
    assert np.all(simulate(d, 0.5, 1.0)["g.out"][-1] == [2.0, -2.0])
    with pytest.raises(WiringError, match=r"expected shape \(2,\), got \(3,\)"):
        d.set_input("g.in", [1, 2, 3])


def test_multirate_times_are_exact_over_a_million_steps():
    """1 ms and 10 ms blocks over 10^6 base steps: every time is t0 + k*h, never accumulated."""
    fast, slow = Clock("fast"), Clock("slow", period=0.01)
    t0, h, n = 0.1, 1e-3, 1_000_000
    tr = Master(Diagram([fast, slow]), h, t0=t0, record=[]).run(t0 + n * h)
    k = np.arange(n + 1)
    assert np.array_equal(tr.t, t0 + k * h)
    assert np.array_equal(np.array(fast.out_t), t0 + k * h)
    assert np.array_equal(np.array(fast.step_t), t0 + k[:-1] * h)
    ks = np.arange(0, n + 1, 10)
    assert np.array_equal(np.array(slow.out_t), t0 + ks * h)
    assert np.array_equal(np.array(slow.step_t), t0 + ks[:-1] * h)
    assert set(slow.step_h) == {10 * h}
    # Accumulating would have drifted: the exact grid differs from a running sum.
    acc = np.cumsum(np.full(n, h)) + t0
    assert np.max(np.abs(acc - (t0 + k[1:] * h))) > 0.0


def test_failure_keeps_partial_trace_and_says_where():
    d = Diagram([Clock("c"), Boom("boom", t_fail=0.5)])
    with pytest.raises(SimulationError, match=r"step 5 \(t = 0.5 s\) failed in block 'boom': "
                                              r"FloatingPointError: deliberate") as err:
        simulate(d, 0.1, 1.0)
    e = err.value
    assert e.block == "boom" and e.t == pytest.approx(0.5)
    assert len(e.trace) == 5 and np.allclose(e.trace["c.out"][:, 0], [0, .1, .2, .3, .4])
    assert isinstance(e.__cause__, FloatingPointError)


# -- generic blocks -----------------------------------------------------------------------------
def test_state_space_continuous_is_exact_zoh():
    """x' = -2x + u, y = x, u = 1: y(t) = (1 - e^{-2t}) / 2 exactly at the grid points."""
    d = Diagram([Step("u", 0.0, 1.0), StateSpace("p", control.ss(-2.0, 1.0, 1.0, 0.0))])
    d.connect("u.out", "p.in")
    tr = simulate(d, 0.05, 2.0)
    assert np.max(np.abs(tr["p.out"][:, 0] - (1 - np.exp(-2 * tr.t)) / 2)) < 1e-14


def test_state_space_discrete_runs_at_its_dt():
    sysd = control.ss(0.5, 1.0, 1.0, 0.0, 0.1)
    d = Diagram([Constant("u", [1.0]), StateSpace("p", sysd)])
    d.connect("u.out", "p.in")
    tr = simulate(d, 0.05, 0.4)
    # x_{k+1} = 0.5 x_k + 1 every 0.1 s, held in between.
    assert np.allclose(tr["p.out"][::2, 0], [0, 1, 1.5, 1.75, 1.875])
    assert np.allclose(tr["p.out"][1::2, 0], [0, 1, 1.5, 1.75])


def test_ode_block_rk4_against_exact_solution():
    blk = ODEBlock("ode", lambda t, x, u: np.array([x[1], -x[0]]), [1.0, 0.0], substeps=4)
    tr = simulate(Diagram([blk]), 0.1, 10.0)
    err = np.max(np.abs(tr["ode.y"][:, 0] - np.cos(tr.t)))
    assert err < 1e-6  # RK4 global error ~ (h/4)^4 * T


def test_sources_sum_zoh_and_recorder():
    d = Diagram([Table("tab", [0.0, 1.0], [[0.0], [2.0]]), Step("st", 0.5, 1.0),
                 Sum("s", 1, "+-"), ZeroOrderHold("zoh", 1, period=0.2),
                 Recorder("rec", {"in": 1}, period=0.1)])
    d.connect("tab.out", "s.in0")
    d.connect("st.out", "s.in1")
    d.connect("s.out", "zoh.in")
    d.connect("zoh.out", "rec.in")
    tr = simulate(d, 0.05, 1.0)
    expect = 2 * tr.t - (tr.t >= 0.5 - 1e-12)
    assert np.allclose(tr["s.out"][:, 0], expect)
    held = expect[(np.arange(len(tr.t)) // 4) * 4]
    assert np.allclose(tr["zoh.out"][:, 0], held)
    rec = d.blocks["rec"]
    assert np.allclose(rec.times, np.arange(11) * 0.1)
    assert np.allclose(rec.data["in"][:, 0], held[::2])
    with pytest.raises(ParameterError, match=r"`times` must be finite, non-decreasing"):
        Table("bad", [0.0, -1.0], [1.0, 2.0])
    with pytest.raises(ParameterError, match=r"`signs` must be a non-empty string"):
        Sum("bad", 1, "+*")


# -- traces -------------------------------------------------------------------------------------
def test_trace_round_trips_npz_and_csv(tmp_path):
    from hycosim.studies.examples.bouncing_ball import build

    d = Diagram([build("located"), Clock("c")])
    tr = simulate(d, 0.01, 1.5)
    assert tr.jumps and tr.jump_counts["ball"][-1] == len(tr.jumps)
    p = tr.save_npz(tmp_path / "tr.npz")
    back = Trace.load_npz(p)
    assert np.array_equal(back.t, tr.t) and np.array_equal(back["ball.x"], tr["ball.x"])
    assert back.jumps == tr.jumps and back.mode_names == {"ball": ["FALL"]}
    assert np.array_equal(back.jump_counts["ball"], tr.jump_counts["ball"])
    tr.save_csv(tmp_path / "tr.csv")
    back = Trace.load_csv(tmp_path / "tr.csv")
    assert np.array_equal(back.t, tr.t)
    assert np.array_equal(back["ball.x"], tr["ball.x"])
    assert [j.t for j in back.jumps] == [j.t for j in tr.jumps]
    with pytest.raises(KeyError, match=r"no signal 'ball.y'.*did you mean 'ball.x'"):
        tr["ball.y"]


def test_hybrid_trace_time_domain_is_monotone():
    """(t, j) is a hybrid time domain: t non-decreasing, j counts the jumps up to t."""
    from hycosim.studies.examples.bouncing_ball import build

    tr = simulate(Diagram([build("located")]), 0.01, 3.0)
    jt = np.array([j.t for j in tr.jumps])
    assert np.all(np.diff(jt) > 0)
    counted = np.searchsorted(jt, tr.t, side="right")
    assert np.array_equal(counted, tr.jump_counts["ball"])
    assert math.isclose(jt[0], math.sqrt(2 / 9.81), abs_tol=1e-9)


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
