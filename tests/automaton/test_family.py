"""HybridFamily: N instances of a sampled hybrid automaton in one block."""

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
    ShapeError,
    SimulationError,
    Trace,
    ZenoError,
)

N = 5
PHASES = np.linspace(0.0, 2.0, N)


class Waves(Block):
    """sin(2 t + phase_i) for each instance, as (N, 1) rows."""

    stateless = True

    def __init__(self):
        super().__init__("waves", outputs={"out": (N, 1)})

    def output(self, t):
        self.y["out"] = np.sin(2.0 * t + PHASES)[:, None]


class Wave(Block):
    stateless = True

    def __init__(self, i):
        super().__init__(f"wave{i}", outputs={"out": 1})
        self.i = i

    def output(self, t):
        self.y["out"] = np.array([np.sin(2.0 * t + PHASES[self.i])])


class Supervisor(HybridFamily):
    """LOW/HIGH on the sign of the input, with hysteresis, dwell and a timed edge."""

    def __init__(self):
        def g(t, x, u):
            return u["s"][:, 0]
        edges = [Edge("LOW", "HIGH", g, +1, hysteresis=0.2, dwell=0.3, name="up"),
                 Edge("HIGH", "LOW", g, -1, hysteresis=0.2, name="down"),
                 Edge("HIGH", "ALARM", lambda t, x, u: u["s"][:, 0] - 0.95, +1, priority=1,
                      name="alarm"),
                 Edge("ALARM", "LOW", None, dwell=0.25, name="clear")]
        super().__init__("sup", N, ["LOW", "HIGH", "ALARM"], edges, "LOW",
                         inputs={"s": (N, 1)}, outputs={"q": (N, 1)}, feedthrough=True,
                         period=0.01)

    def _output(self, t):
        self.y["q"] = self.mode_index[:, None].astype(float)


def single(i):
    def g(t, x, u):
        return float(u["s"][0])
    edges = [Edge("LOW", "HIGH", g, +1, hysteresis=0.2, dwell=0.3, name="up"),
             Edge("HIGH", "LOW", g, -1, hysteresis=0.2, name="down"),
             Edge("HIGH", "ALARM", lambda t, x, u: float(u["s"][0]) - 0.95, +1, priority=1,
                  name="alarm"),
             Edge("ALARM", "LOW", None, dwell=0.25, name="clear")]
    modes = [Mode(q, output=lambda t, x, u: {"q": np.zeros(1)}) for q in ("LOW", "HIGH", "ALARM")]
    return HybridAutomaton(f"h{i}", modes, edges, "LOW", inputs={"s": 1}, outputs={"q": 1},
                           feedthrough=True, period=0.01)


def test_family_matches_n_single_automata():
    d = Diagram([Waves(), Supervisor()])
    d.connect("waves.out", "sup.s")
    tr = Master(d, 0.01).run(6.0)
    d2 = Diagram()
    for i in range(N):
        d2.add(Wave(i))
        d2.add(single(i))
        d2.connect(f"wave{i}.out", f"h{i}.s")
    tr2 = Master(d2, 0.01).run(6.0)
    assert tr.modes["sup"].shape == (601, N)
    for i in range(N):
        assert np.array_equal(tr.modes["sup"][:, i], tr2.modes[f"h{i}"])
        fam = [(j.t, j.edge, j.j) for j in tr.jumps if j.instance == i]
        one = [(j.t, j.edge, j.j) for j in tr2.jumps if j.block == f"h{i}"]
        assert fam == one and len(fam) > 5
    # every edge, the timed one and the priority edge included, was exercised
    assert {j.edge for j in tr.jumps} == {"up", "down", "alarm", "clear"}


def test_family_trace_round_trips_with_instances(tmp_path):
    d = Diagram([Waves(), Supervisor()])
    d.connect("waves.out", "sup.s")
    tr = Master(d, 0.01).run(2.0)
    for save, load in (("save_npz", Trace.load_npz), ("save_csv", Trace.load_csv)):
        path = getattr(tr, save)(tmp_path / f"t.{save[5:]}")
        back = load(path)
        assert np.array_equal(back.modes["sup"], tr.modes["sup"])
        assert np.array_equal(back.jump_counts["sup"], tr.jump_counts["sup"])
        assert [(j.t, j.instance, j.edge) for j in back.jumps] == \
            [(j.t, j.instance, j.edge) for j in tr.jumps]


def test_family_rollback_is_exact():
    sup = Supervisor()
    sup.initialize(0.0)
    for k in range(50):
        sup.u["s"] = np.sin(2.0 * 0.01 * k + PHASES)[:, None]
        sup.output(0.01 * k)
    snap = sup.get_state()
    seq = []
    for k in range(50, 150):
        sup.u["s"] = np.sin(2.0 * 0.01 * k + PHASES)[:, None]
        sup.output(0.01 * k)
        seq.append(sup.mode_index.copy())
    sup.set_state(snap)
    for k in range(50, 150):
        sup.u["s"] = np.sin(2.0 * 0.01 * k + PHASES)[:, None]
        sup.output(0.01 * k)
        assert np.array_equal(sup.mode_index, seq[k - 50])


def test_nan_guard_is_an_error():
    fam = HybridFamily("f", 3, ["A", "B"], [Edge("A", "B", lambda t, x, u: np.array(
        [0.0, np.nan, 1.0]))], "A")
    fam.initialize(0.0)
    with pytest.raises(SimulationError, match=r"family 'f': the guard of edge 'A->B' is NaN at "
                                              r"t = 0 s for instance\(s\) \[1\]"):
        fam.settle(0.0)


def test_zeno_is_reported_with_instances():
    g = (lambda t, x, u: np.array([1.0, -1.0]))
    fam = HybridFamily("f", 2, ["A", "B"], [Edge("A", "B", g), Edge("B", "A", g)], "A",
                       max_jumps=10)
    fam.initialize(0.0)
    # B -> A has direction +1 too, so instance 0 flips forever at one instant
    with pytest.raises(ZenoError, match=r"instance\(s\) \[0\] jumped more than 10 times"):
        fam.settle(0.0)


def test_family_validation():
    g = (lambda t, x, u: np.zeros(2))
    with pytest.raises(ParameterError, match=r"edge 'A->C': unknown target mode 'C'"):
        HybridFamily("f", 2, ["A", "B"], [Edge("A", "C", g)], "A")
    with pytest.raises(ParameterError, match=r"`direction` must be \+1 or -1; got 0"):
        HybridFamily("f", 2, ["A", "B"], [Edge("A", "B", g, 0)], "A")
    with pytest.raises(ParameterError, match=r"two unguarded edges"):
        HybridFamily("f", 2, ["A", "B"], [Edge("A", "B"), Edge("A", "A")], "A")
    with pytest.raises(ShapeError, match=r"`init_mode` must be one mode or 2 modes; got 3"):
        HybridFamily("f", 2, ["A", "B"], [], ["A", "B", "A"])
    with pytest.raises(ParameterError, match=r"`init_mode`: unknown mode 'Q'"):
        HybridFamily("f", 2, ["A", "B"], [], "Q")
    with pytest.raises(ParameterError, match=r"`instances` must be a positive int; got 0"):
        HybridFamily("f", 0, ["A"], [], "A")
    fam = HybridFamily("f", 2, ["A", "B"], [Edge("A", "B", lambda t, x, u: np.zeros(3))], "A")
    fam.initialize(0.0)
    with pytest.raises(ShapeError, match=r"guard of edge 'A->B' returned shape \(3,\); "
                                         r"expected \(2,\)"):
        fam.settle(0.0)
