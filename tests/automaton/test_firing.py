"""The one firing engine (automaton.firing): its rules, and the single automaton and the
family (numpy and compiled rounds) taking the same jumps through it."""

import numpy as np
import pytest
from hycosim.automaton import (
    Block,
    Diagram,
    Edge,
    HybridAutomaton,
    HybridFamily,
    Master,
    Mode,
    ParameterError,
)
from hycosim.automaton.firing import Firing
from hycosim.automaton.protocols import Located, Modal
from hypothesis import given, settings
from hypothesis import strategies as st

MODES = ["A", "B", "C"]


class Signals(Block):
    """s_i(t) = amp_i sin(w_i t + phase_i) + bias_i for N instances, as (N, 1) rows."""

    stateless = True

    def __init__(self, name, amp, w, phase, bias, rows=True):
        self.p = [np.asarray(v, dtype=float) for v in (amp, w, phase, bias)]
        super().__init__(name, outputs={"s": (self.p[0].size, 1) if rows else 1})

    def values(self, t):
        a, w, ph, b = self.p
        return a * np.sin(w * t + ph) + b


class Row(Signals):
    """Instance ``i``'s signal, taken from the same vectorised expression (so it is the
    family's value to the bit)."""

    def __init__(self, name, i, *p):
        super().__init__(name, *p, rows=False)
        self.i = i

    def output(self, t):
        self.y["s"] = self.values(t)[self.i:self.i + 1]


class Rows(Signals):
    def output(self, t):
        self.y["s"] = self.values(t)[:, None]


def edge_specs(h_up, h_down, d_up, d_down, prio, d_timed, c_bc, c_ac):
    """(source, target, guard offset, direction, hysteresis, dwell, priority, reset, name):
    a hysteresis pair on s, and out of each of its modes a second edge on an offset of s
    whose guard overlaps the pair's and with the same dwell (so both are often enabled
    when the dwell ends: priority, then declaration order, decides), a timed edge, resets
    on two edges."""
    return [("A", "B", 0.0, +1, h_up, d_up, 0, True, "up"),
            ("B", "A", 0.0, -1, h_down, d_down, 0, False, "down"),
            ("B", "C", c_bc, -1, 0.0, d_down, prio[0], True, "bc"),
            ("A", "C", c_ac, +1, 0.0, d_up, prio[1], False, "ac"),
            ("C", "A", None, +1, 0.0, d_timed, 0, False, "timed")]


def single(name, specs, init="A"):
    def scalar(c):
        return lambda t, x, u: float(u["s"][0]) - c
    edges = [Edge(s, d, None if c is None else scalar(c), k, priority=p, hysteresis=h,
                  dwell=dw, name=n, reset=(lambda t, x, u: x + 1.0) if r else None)
             for s, d, c, k, h, dw, p, r, n in specs]
    modes = [Mode(q, output=lambda t, x, u: {"x": x.copy()}) for q in MODES]
    return HybridAutomaton(name, modes, edges, init, x0=[0.0], inputs={"s": 1},
                           outputs={"x": 1}, feedthrough=True)


class Family(HybridFamily):
    def _output(self, t):
        self.y["x"] = self.x.copy()


def family(n, specs, init, kernel):
    def vector(c):
        return lambda t, x, u: u["s"][:, 0] - c
    edges = [Edge(s, d, None if c is None else vector(c), k, priority=p, hysteresis=h,
                  dwell=dw, name=n_, reset=(lambda t, x, u, idx: x[idx] + 1.0) if r else None)
             for s, d, c, k, h, dw, p, r, n_ in specs]
    return Family("fam", n, MODES, edges, init, x0=np.zeros((n, 1)), inputs={"s": (n, 1)},
                  outputs={"x": (n, 1)}, feedthrough=True, kernel=kernel)


def jumps_of(tr, block, instance=None):
    return [(j.t, j.j, j.edge, j.source, j.target) for j in tr.jumps
            if j.block == block and (instance is None or j.instance == instance)]


@settings(max_examples=20, deadline=None)
@given(n=st.integers(1, 4), same=st.booleans(), data=st.data(),
       h=st.tuples(*[st.floats(0.0, 0.4)] * 2), dw=st.tuples(*[st.floats(0.0, 0.3)] * 2),
       prio=st.tuples(*[st.integers(-1, 1)] * 2), d_timed=st.floats(0.05, 0.4),
       c=st.tuples(st.floats(-0.5, 0.3), st.floats(0.0, 0.8)))
def test_one_automaton_and_a_family_of_n_take_the_same_jumps(n, same, data, h, dw, prio,
                                                               d_timed, c):
    """N single automata and one family of N (identical or different instances, each
    round numpy and compiled) on random guard signals, hysteresis and dwell: the same
    modes at every sample, the same jump records (their ``guard`` too: the signed distance
    ``d*g - b`` past the threshold, checked against the signals), the same states after
    the resets."""
    vals = st.floats(0.3, 1.5)
    if same:
        p = [np.full(n, data.draw(v)) for v in (vals, st.floats(1.0, 9.0), st.floats(0, 6),
                                                st.floats(-0.3, 0.3))]
        init = "A"
    else:
        p = [np.array(data.draw(st.lists(v, min_size=n, max_size=n)))
             for v in (vals, st.floats(1.0, 9.0), st.floats(0, 6), st.floats(-0.3, 0.3))]
        init = data.draw(st.lists(st.sampled_from(["A", "B"]), min_size=n, max_size=n))
    specs = edge_specs(h[0], h[1], dw[0], dw[1], prio, d_timed, c[0], c[1])
    d1 = Diagram()
    for i in range(n):
        d1.add(Row(f"s{i}", i, *p))
        d1.add(single(f"h{i}", specs, init if init == "A" else init[i]))
        d1.connect(f"s{i}.s", f"h{i}.s")
    one = Master(d1, 0.01).run(3.0)
    ref = None
    for kernel in ("numpy", "c"):
        d2 = Diagram([Rows("sig", *p), family(n, specs, init, kernel)])
        d2.connect("sig.s", "fam.s")
        fam = Master(d2, 0.01).run(3.0)
        for i in range(n):
            assert np.array_equal(fam.modes["fam"][:, i], one.modes[f"h{i}"])
            assert np.array_equal(fam.jump_counts["fam"][:, i], one.jump_counts[f"h{i}"])
            assert jumps_of(fam, "fam", i) == jumps_of(one, f"h{i}")
            assert np.array_equal(d2.blocks["fam"].x[i], d1.blocks[f"h{i}"].x)  # resets
            # both record the same guard field, to the bit: phi = d*g - b before the reset
            g1 = [j.guard for j in one.jumps if j.block == f"h{i}"]
            g2 = [j.guard for j in fam.jumps if j.instance == i]
            assert g2 == g1
            spec = {e[8]: e for e in specs}
            sig = Rows("ref", *p)
            for j in (j for j in one.jumps if j.block == f"h{i}"):
                _, _, off, d, hyst, *_ = spec[j.edge]
                want = 0.0 if off is None else d * (sig.values(j.t)[i] - off) - hyst
                assert j.guard == pytest.approx(want, abs=1e-12), j
                assert j.guard > 0.0 if off is not None else j.guard == 0.0
        got = jumps_of(fam, "fam")
        assert ref is None or got == ref  # the two rounds agree
        ref = got


def test_the_property_test_exercises_every_edge_priority_and_cascades():
    """One fixed draw of the property test takes every edge, and cascades (two jumps of
    one instance at one instant); and priority decides: lowering one changes the jumps."""
    p = [np.array(v) for v in ([1.2, 0.8, 1.0], [3.0, 5.0, 7.0], [0.0, 1.0, 2.0],
                               [0.0, 0.1, -0.1])]
    runs = []
    for prio in ((0, 1), (0, -1)):
        d = Diagram([Rows("sig", *p),
                     family(3, edge_specs(0.1, 0.1, 0.0, 0.1, prio, 0.1, 0.0, 0.3), "A",
                            "numpy")])
        d.connect("sig.s", "fam.s")
        runs.append(Master(d, 0.01).run(3.0))
    tr = runs[0]
    assert {j.edge for j in tr.jumps} == {"up", "down", "bc", "ac", "timed"}
    seen = [(j.t, j.instance) for j in tr.jumps]
    assert len(seen) > len(set(seen))
    assert jumps_of(runs[1], "fam") != jumps_of(tr, "fam")


# -- the engine's rules, directly ---------------------------------------------------------
def engine(edges, init, **kw):
    return Firing(edges, MODES, init, **kw)


def values(g):
    return lambda i: (np.asarray(g[i], dtype=float), bool(np.isnan(g[i]).any()))


def never(i, t, idx):
    raise AssertionError(f"NaN reported for edge {i}, instances {idx}")


def test_priority_then_declaration_order_chooses_the_edge():
    e = [Edge("A", "B", lambda *a: 0, name="first"), Edge("A", "C", lambda *a: 0, name="second"),
         Edge("A", "B", lambda *a: 0, priority=1, name="urgent")]
    f = engine(e, [0, 0, 0])
    on, off = np.ones(3), -np.ones(3)
    fired, n = f.select(0.0, values({0: on, 1: on, 2: np.array([1.0, -1.0, -1.0])}), never)
    assert fired.tolist() == [2, 0, 0] and n == 3
    fired, n = f.select(0.0, values({0: off, 1: on, 2: off}), never)
    assert fired.tolist() == [1, 1, 1] and n == 3


def test_a_taken_edge_waits_for_its_guard_to_clear_and_the_others_are_armed():
    e = [Edge("A", "A", lambda *a: 0, name="self"), Edge("A", "B", lambda *a: 0, name="ab")]
    f = engine(e, [0])
    f.take(f.select(0.0, values({0: [1.0], 1: [-1.0]}), never)[0], 0.0)
    assert f.jump_count.tolist() == [1] and f.armed[:, 0].tolist() == [False, True]
    assert f.select(0.1, values({0: [1.0], 1: [-1.0]}), never)[1] == 0  # still enabled
    assert f.select(0.2, values({0: [-1.0], 1: [-1.0]}), never)[1] == 0  # cleared: armed
    assert f.armed[0, 0]
    assert f.select(0.3, values({0: [1.0], 1: [-1.0]}), never)[0].tolist() == [0]


def test_dwell_has_a_picosecond_of_slack_and_hysteresis_a_strict_band():
    e = [Edge("A", "B", lambda *a: 0, hysteresis=0.5, dwell=0.2)]
    f = engine(e, [0, 0, 0])
    f.reset(1.0)
    g = values({0: np.array([0.6, 0.5, 0.6])})
    assert f.select(1.2 - 1e-10, g, never)[1] == 0
    assert f.select(1.2 - 1e-13, g, never)[0].tolist() == [0, -1, 0]
    assert f.ready(0, 1.0).tolist() == [False] * 3 and bool(f.ready(0, 1.3, 1))


def test_nan_is_reported_only_where_its_edge_is_visited():
    e = [Edge("A", "B", lambda *a: 0, priority=1), Edge("A", "C", lambda *a: 0)]
    f = engine(e, [0, 0, 1])
    got = []
    fired, _ = f.select(0.0, values({0: np.array([1.0, -1.0, np.nan]),
                                     1: np.array([np.nan, np.nan, 0.0])}),
                        lambda i, t, idx: got.append((i, idx.tolist())))
    # instance 0 took the first edge, so its second is not visited; instance 2 is in B
    assert got == [(1, [1])] and fired.tolist() == [0, -1, -1]


def test_zeno_counts_each_instance_in_its_window():
    f = engine([Edge("A", "A", None)], [0, 0], max_jumps=2, zeno_window=1e-3)
    assert f.count([0], 0.0).size == 0 and f.count([0, 1], 5e-4).size == 0
    assert f.count([0], 9e-4).tolist() == [0]  # three jumps of instance 0 within 1 ms
    assert f.count([0], 2e-3).size == 0 and f.cluster_size(0) == 1  # a new window
    state = f.get_state()
    f.count([1], 6e-4)
    f.set_state(state)  # the clusters roll back with the rest
    assert f.cluster_size(1) == 1


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sets(st.integers(0, 5), min_size=1),
                          st.floats(0.0, 2e-3)), min_size=1, max_size=12))
def test_count_at_the_instances_equals_count_by_mask(rounds):
    # the family's native rounds count by the instances that jumped: the same clusters and
    # the same instances past max_jumps as count's mask over all of them
    a, b = (engine([Edge("A", "A", None)], [0] * 6, max_jumps=2, zeno_window=1e-3)
            for _ in range(2))
    t = 0.0
    for idx, dt in rounds:
        t += dt
        k = np.array(sorted(idx), dtype=np.int64)
        mask = np.zeros(6, dtype=bool)
        mask[k] = True
        assert b.count_at(k, t).tolist() == a.count(mask, t).tolist()
        assert [b.cluster_size(i) for i in range(6)] == [a.cluster_size(i) for i in range(6)]
    assert np.array_equal(b.get_state()[4], a.get_state()[4])


def test_bad_engine_parameters_are_refused():
    with pytest.raises(ParameterError, match=r"`max_jumps` must be a positive int; got 0"):
        engine([Edge("A", "B")], [0], max_jumps=0)
    with pytest.raises(ParameterError, match=r"`zeno_window`"):
        engine([Edge("A", "B")], [0], zeno_window=-1.0)


def test_the_automaton_and_the_family_declare_the_masters_protocols():
    specs = edge_specs(0.1, 0.1, 0.0, 0.0, (0, 0), 0.1, -0.2, 0.5)
    a, fam = single("h", specs), family(2, specs, "A", "numpy")
    assert isinstance(a, Located) and isinstance(fam, Modal) and not isinstance(fam, Located)
    assert isinstance(a.mode_index, int) and a.mode_index == 0 and a.jump_count == 0


def test_a_located_jump_records_its_distance_past_the_threshold():
    """A located crossing of x = 1 + b (flow x' = 1, band b = 0.2, direction -1 on the
    guard 1 - x): the record is phi = d*g - b, just past 0 (the event put on its right
    side), not the oriented guard d*g = b; the reverse edge's record is the same rule."""
    def g(t, x, u):
        return 1.0 - x[0]
    flow = {"UP": lambda t, x, u: np.array([1.0]), "DOWN": lambda t, x, u: np.array([-1.0])}
    modes = [Mode(q, flow=f, output=lambda t, x, u: {"x": x.copy()}) for q, f in flow.items()]
    edges = [Edge("UP", "DOWN", g, -1, hysteresis=0.2, name="top"),
             Edge("DOWN", "UP", g, +1, hysteresis=0.2, name="bottom")]
    h = HybridAutomaton("h", modes, edges, "UP", x0=[0.0], outputs={"x": 1},
                        semantics="located")
    tr = Master(Diagram([h]), 0.1).run(2.0)
    assert [j.edge for j in tr.jumps] == ["top", "bottom"]
    assert [j.t for j in tr.jumps] == pytest.approx([1.2, 1.6], abs=1e-6)
    for j in tr.jumps:
        assert 0.0 < j.guard < 1e-6, j
