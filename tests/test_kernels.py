"""The compiled block kernels against their numpy paths (the reference), 1e-12.

Each block is built twice, ``kernel='c'`` and ``kernel='numpy'``, fed the same
random inputs for many steps (inputs that make the paths branch: saturation,
tilt limits, bounds that bind, switches, faults), and every output and state
compared. The closed loop is checked on paper-noise and paper-fault.
"""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from automaton import Block, Diagram, Master
from automaton.exceptions import ParameterError, SimulationError, ZenoError
from automaton.hybrid import Edge
from automaton.native import Buffers, Call, choose, family_kernel
from automaton.family import HybridFamily
from components.control.blocks import ControllerBlock, MPCController, TubeController
from components.control.mpc import LinearMPC
from components.control.tube import TubeMPC
from components.formation.consensus import ConsensusLaw
from components.formation.graph import build_topology
from components.native import kernels
from components.quadrotor.attitude import AttitudeError, attitude_error_model, attitude_switch
from components.quadrotor.mixer import Mixer, RotorFault
from components.quadrotor.position import PositionLayer

TOL = 1e-12

_CC = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")  # as the build
pytestmark = pytest.mark.skipif(_CC is None or shutil.which(_CC) is None,
                                reason="no C compiler for the kernels")


def test_the_kernels_build_where_there_is_a_compiler():
    assert kernels() is not None and family_kernel() is not None


def _twins(make):
    c, n = make("c"), make("numpy")
    assert c._lib is not None and n._lib is None
    return c, n


def _drive(blocks, inputs, steps: int, h: float = 0.01, after=None):
    """Feed both blocks the inputs ``inputs(k)`` for ``steps`` steps; compare every
    output (and ``after(block)`` if given) at each step."""
    for b in blocks:
        b.initialize(0.0)
    for k in range(steps):
        t = k * h
        u = inputs(k)
        for b in blocks:
            for p, v in u.items():
                b.u[p] = v.copy()
            b.output(t)
        c, n = blocks
        for p in n.y:
            np.testing.assert_allclose(c.y[p], n.y[p], rtol=0, atol=TOL, err_msg=f"{p} @ {k}")
        if after is not None:
            np.testing.assert_allclose(after(c), after(n), rtol=0, atol=TOL)
        for b in blocks:
            b.do_step(t, h)


def test_position_layer_with_limits_and_observer():
    rng = np.random.default_rng(1)
    N = 7
    c, n = _twins(lambda k: PositionLayer("l", instances=N, observer_bandwidth=5.0, kernel=k))

    def inputs(k):
        X = rng.normal(0, 0.3, (N, 12))
        X[:, 8] = rng.uniform(-np.pi, np.pi, N)
        # large horizontal demands hit the tilt limit, low vertical ones the thrust floor
        return {"accel": rng.normal(0, 6.0, (N, 3)), "state": X,
                "psi_ref": np.array([rng.uniform(-1, 1)])}

    _drive((c, n), inputs, 60, after=lambda b: b.d_hat)
    assert np.abs(n.d_hat).max() > 0.1  # the observer did move


def test_attitude_error_wraps_yaw_and_differences_the_reference():
    rng = np.random.default_rng(2)
    c, n = _twins(lambda k: AttitudeError("e", 0.01, instances=5, kernel=k))

    def inputs(k):
        X = rng.normal(0, 1.0, (5, 12))
        X[:, 8] = rng.uniform(-3 * np.pi, 3 * np.pi, 5)  # wraps on both sides
        return {"state": X, "attitude_ref": rng.normal(0, 1.0, (5, 3))}

    _drive((c, n), inputs, 30)


@pytest.mark.parametrize("topology,N,sparse", [("ring", 6, None), ("complete", 5, None),
                                               ("random", 40, True)])
def test_consensus_law_and_estimator(topology, N, sparse):
    rng = np.random.default_rng(3)
    topo = build_topology(topology, N, [0], 1.0)
    offs = rng.normal(0, 1, (N, 3))
    c, n = _twins(lambda k: ConsensusLaw("law", topo, 1.5, 2.5, offs, estimator_gain=20.0,
                                         array_ports=True, sparse=sparse, kernel=k))

    def inputs(k):
        return {"state": rng.normal(0, 1, (N, 12)), "reference": rng.normal(0, 1, 9)}

    _drive((c, n), inputs, 40, after=lambda b: b.a_hat)
    assert np.abs(n.a_hat).max() > 0.01


def test_consensus_law_with_a_sensing_range_follows_the_topology_in_force():
    rng = np.random.default_rng(4)
    topo = build_topology("complete", 6, [0], 1.0)
    c, n = _twins(lambda k: ConsensusLaw("law", topo, 1.0, 2.0, sensing_range=1.5,
                                         array_ports=True, kernel=k))

    def inputs(k):
        X = rng.normal(0, 1.0, (6, 12))
        return {"state": X, "reference": rng.normal(0, 1, 9)}

    _drive((c, n), inputs, 20, after=lambda b: b.a_hat)
    assert len(n.log.sequence) > 1


@pytest.mark.parametrize("lag", [None, 0.02])
def test_mixer_with_saturation_faults_and_lag(lag):
    rng = np.random.default_rng(5)
    faults = {0: [RotorFault(1, 0.6, 0.05)], 2: [RotorFault(3, 0.0, 0.1)]}
    c, n = _twins(lambda k: Mixer("mix", faults=faults, motor_tau=lag, instances=4, kernel=k))

    def inputs(k):
        return {"f_t": rng.uniform(0, 40, (4, 1)), "torque": rng.normal(0, 0.5, (4, 3))}

    _drive((c, n), inputs, 30)


def _designs(E=False, reference=False):
    A, B = attitude_error_model([0.0075, 0.0075, 0.013], 0.01)
    kw = dict(Np=10, Nc=4, Q=np.diag([100.0] * 3 + [1.0] * 3), R=0.1 * np.eye(3),
              u_min=np.full(3, -0.08), u_max=np.full(3, 0.08), du_min=np.full(3, -0.01),
              du_max=np.full(3, 0.01), E=B if E else None)
    mpc = LinearMPC(A, B, **kw, reference=reference)
    tube = TubeMPC(A, B, **kw, w_bar=np.full(6, 1e-5))
    return mpc, tube


@pytest.mark.parametrize("E,reference", [(False, False), (True, True)])
def test_mpc_controller_fast_path_and_qp_rows(E, reference):
    rng = np.random.default_rng(6)
    mpc, _ = _designs(E, reference)
    N = 6
    c, n = _twins(lambda k: MPCController("m", mpc, instances=N, period=0.01, kernel=k))

    def inputs(k):
        # mostly small errors (unconstrained), some large (the QP, bounds active)
        X = rng.normal(0, 2e-4, (N, 6)) * np.where(rng.random((N, 1)) < 0.3, 100.0, 1.0)
        u = {"x": X}
        if reference:
            u["r"] = rng.normal(0, 1e-4, (N, 6))
        if E:
            u["d"] = rng.normal(0, 1e-4, (N, 3))
        return u

    _drive((c, n), inputs, 40, after=lambda b: b.plans)
    counts = n.counts
    assert counts[:, 0].sum() > 0 and counts[:, 1].sum() > 0  # both paths were taken
    np.testing.assert_array_equal(c.counts, counts)


def test_tube_controller_fast_path_qp_and_projection():
    rng = np.random.default_rng(7)
    _, tube = _designs()
    N = 6
    c, n = _twins(lambda k: TubeController("t", tube, instances=N, period=0.01, kernel=k))

    def inputs(k):
        X = rng.normal(0, 0.02, (N, 6)) * np.where(rng.random((N, 1)) < 0.3, 30.0, 1.0)
        return {"x": X}

    _drive((c, n), inputs, 40, after=lambda b: np.hstack([b.z, b.v, b.plans]))
    np.testing.assert_array_equal(c.counts, n.counts)
    np.testing.assert_array_equal(c.projected, n.projected)
    assert n.counts[:, 1].sum() > 0 and n.projected.sum() > 0


@pytest.mark.parametrize("hysteresis,dwell", [(0.0, 0.0), (0.004, 0.03)])
def test_switching_controller_modes_jumps_and_inputs(hysteresis, dwell):
    rng = np.random.default_rng(8)
    mpc, tube = _designs()
    N = 8

    c, n = _twins(lambda k: attitude_switch("ctrl", mpc, tube, 0.01, eps=0.02,
                                            hysteresis=hysteresis, dwell=dwell, instances=N,
                                            kernel=k))
    assert c._compiled and not n._compiled

    def inputs(k):
        return {"x": rng.normal(0, 0.02, (N, 6))}

    _drive((c, n), inputs, 80, after=lambda b: b.mode_index.astype(float))
    assert len(n.jumps) > 10
    assert [(j.t, j.instance, j.edge, j.guard) for j in c.jumps] == \
        [(j.t, j.instance, j.edge, j.guard) for j in n.jumps]


class _Src(Block):
    """Family inputs: a guard signal per instance that crosses zero often."""

    def __init__(self, N):
        super().__init__("src", outputs={"g": (N, 1)})
        self.N = N

    def output(self, t):
        # fast and slow crossings: some instances stay long enough in B for B->C
        self.y["g"] = np.sin(np.geomspace(40.0, 2.0, self.N) * t + np.arange(self.N))[:, None]


def _family(kernel, N=5):
    def g(t, x, u):
        return u["g"][:, 0]

    edges = [Edge("A", "B", g, +1, hysteresis=0.1), Edge("B", "A", g, -1, dwell=0.05),
             Edge("B", "C", None, dwell=0.2, priority=1), Edge("C", "A", g, +1)]
    return HybridFamily("fam", N, ["A", "B", "C"], edges, "A", inputs={"g": (N, 1)},
                        feedthrough=True, kernel=kernel)


def test_family_round_with_timed_edges_priority_and_dwell_equals_numpy():
    traces = []
    for kernel in ("c", "numpy"):
        d = Diagram([_Src(5), _family(kernel)])
        d.connect("src.g", "fam.g")
        traces.append(Master(d, 0.01).run(3.0))
    c, n = traces
    np.testing.assert_array_equal(c.modes["fam"], n.modes["fam"])
    assert [(j.t, j.instance, j.edge) for j in c.jumps] == \
        [(j.t, j.instance, j.edge) for j in n.jumps]
    assert {j.edge for j in n.jumps} == {"A->B", "B->A", "B->C", "C->A"}


def test_family_kernel_reports_a_nan_guard_and_zeno_like_numpy():
    for kernel in ("c", "numpy"):
        fam = _family(kernel, 3)
        fam.initialize(0.0)
        fam.u["g"] = np.array([[0.0], [np.nan], [0.0]])
        with pytest.raises(Exception, match=r"guard of edge 'A->B' is NaN at t = 0 s for "
                                            r"instance\(s\) \[1\]"):
            fam.settle(0.0)

    def always(t, x, u):
        return np.ones(2)

    for kernel in ("c", "numpy"):
        fam = HybridFamily("z", 2, ["A", "B"], [Edge("A", "B", always), Edge("B", "A", always)],
                           "A", kernel=kernel, max_jumps=5)
        fam.initialize(0.0)
        with pytest.raises(ZenoError, match=r"instance\(s\) \[0, 1\] jumped more than 5 times"):
            fam.settle(0.0)


def test_closed_loop_paper_runs_agree_with_numpy(monkeypatch):
    from studies.run import simulate_scenario
    from studies.scenario import load_scenario

    for name, duration in (("paper-noise", 6.0), ("paper-fault", 14.0)):
        sc = load_scenario(name, {"duration": duration})
        runs = []
        for env in ("numpy", "auto"):
            monkeypatch.setenv("HYCOSIM_KERNEL", env)
            runs.append(simulate_scenario(sc, "hybrid")[:2])
        (a, sa), (b, sb) = runs
        assert sa["status"] == sb["status"]
        for k in a.signals:
            np.testing.assert_allclose(b.signals[k], a.signals[k], rtol=0, atol=1e-9)
        assert [(j.t, j.instance) for j in a.jumps] == [(j.t, j.instance) for j in b.jumps]
        assert len(a.jumps) > 0


def test_kernel_choice_and_buffers_are_checked(monkeypatch):
    with pytest.raises(ParameterError, match=r"`kernel` must be 'auto', 'c' or 'numpy'; "
                                             r"got 'fortran'"):
        PositionLayer("l", instances=2, kernel="fortran")
    with pytest.raises(ParameterError, match=r"`kernel` = 'c' needs the compiled kernels, which "
                                             r"could not be built here"):
        choose("c", lambda: None)
    assert choose("auto", lambda: None) is None
    monkeypatch.setenv("HYCOSIM_KERNEL", "numpy")
    assert PositionLayer("l", instances=2)._lib is None
    assert PositionLayer("l", instances=2, kernel="c")._lib is not None
    with pytest.raises(ValueError, match=r"buffer 'x' must be C-contiguous"):
        Buffers(x=np.zeros((4, 4))[:, 1])
    with pytest.raises(ValueError, match=r"argument 2 of the kernel call must be a "
                                         r"C-contiguous array; got strides \(32,\)"):
        Call(len, 4, np.zeros(3), np.zeros((4, 4))[:, 1])
    call = Call(lambda p: 7, 4, None, True)  # words: ints as they are, None as 0
    assert call() == 7 and call.a.tolist() == [4, 0, 1]


class _Out(Block):
    """A block whose output ``y`` is whatever the test sets."""

    def __init__(self, shape):
        super().__init__("b", outputs={"y": shape})


@pytest.mark.parametrize("value,error", [
    (np.ones((3, 2)), None),
    (np.ones((6, 6))[::2, ::3], None),                     # strided view, finite
    ([[1.0, 2.0]] * 3, None),                             # a list converts: accepted
    (np.ones((3, 2), dtype=int), None),                   # ints are finite
    (np.array([[1.0, 2.0], [np.nan, 0.0], [0.0, 0.0]]), r"to a non-finite value at index \(1, 0\)"),
    (np.full((6, 4), np.inf)[::2, ::2], r"to a non-finite value at index \(0, 0\)"),
    (np.ones((2, 3)), r"with shape \(2, 3\); its port declares \(3, 2\)"),
    (np.ones(6), r"with shape \(6,\); its port declares \(3, 2\)"),
])
def test_output_check_compiled_and_numpy_agree(value, error):
    from automaton.master import _OutputCheck

    for kernel in ("c", "numpy"):
        b = _Out((3, 2))
        check = _OutputCheck([b], kernel)
        assert (check._lib is not None) == (kernel == "c")
        b.y["y"] = value
        if error is None:
            check(0.5, 3)
        else:
            with pytest.raises(SimulationError, match=r"block 'b' set output 'y' " + error):
                check(0.5, 3)


def test_a_design_too_big_for_the_kernels_keeps_numpy():
    from components.native import fits

    A, B = np.array([[1.0, 0.01], [0.0, 1.0]]), np.array([[0.0], [0.01]])
    big = LinearMPC(A, B, Np=300, Nc=300, Q=np.eye(2), R=np.eye(1), u_min=-1.0, u_max=1.0,
                    du_min=-0.1, du_max=0.1)  # v has 2 Nc m = 600 > 512 entries
    assert not fits(big) and fits(_designs()[0])
    assert MPCController("m", big, instances=3, kernel="c")._lib is None
    assert not fits(_designs()[1].nominal, 65, 3)


def test_nan_inputs_stay_nan_as_in_numpy():
    """C's fmin/fmax would drop a NaN; the kernels keep numpy's propagation."""
    for make, inputs in [
        (lambda k: Mixer("mix", instances=2, kernel=k),
         {"f_t": np.array([[np.nan], [20.0]]), "torque": np.zeros((2, 3))}),
        (lambda k: PositionLayer("l", instances=2, kernel=k),
         {"accel": np.array([[np.nan, 0.0, 0.0], [0.0, 0.0, 0.0]]), "state": np.zeros((2, 12)),
          "psi_ref": np.zeros(1)})]:
        c, n = _twins(make)
        for b in (c, n):
            b.initialize(0.0)
            b.u.update({p: v.copy() for p, v in inputs.items()})
            b.output(0.0)
        for p in n.y:
            np.testing.assert_array_equal(c.y[p], n.y[p])
        assert np.isnan(n.y["f_t"][0, 0])


class _Bang(ControllerBlock):  # a user's controller: it implements _control only
    def _control(self, t, idx):
        return -np.sign(self.rows("x")[idx][:, :3])


def test_a_controller_subclass_with_its_own_control_runs_under_auto():
    blk = _Bang("bang", 6, 3, instances=4, period=0.01)
    assert blk._lib is None and MPCController._compiles() and not _Bang._compiles()
    blk.initialize(0.0)
    blk.u["x"] = np.ones((4, 6))
    blk.output(0.0)
    np.testing.assert_array_equal(blk.y["u"], -np.ones((4, 3)))


def test_guards_of_a_round_see_its_start_and_skip_empty_modes():
    """Both paths: the guards of a round are evaluated at its start, so an edge's reset
    does not change what a later edge of the same round sees; no guard of an edge
    leaving an empty mode is called."""
    calls = []

    def g1(t, x, u):
        return x[:, 0] - 0.5

    def g2(t, x, u):  # every instance reads instance 0's state
        return np.full(len(x), x[0, 0] - 0.5)

    def zero(t, x, u, idx):
        return np.zeros((len(idx), 1))

    def g_from_c(t, x, u):
        calls.append(t)
        return np.ones(len(x))

    for kernel in ("c", "numpy"):
        calls.clear()
        fam = HybridFamily("f", 2, ["A", "B", "C"],
                           [Edge("A", "B", g1, reset=zero), Edge("A", "C", g2),
                            Edge("C", "A", g_from_c, priority=-1)], "A",
                           x0=[[1.0], [0.0]], kernel=kernel)
        fam.initialize(0.0)
        fam.settle(0.0)
        # instance 0 takes A->B (its reset zeroes x0); instance 1 still sees x0 = 1 in
        # that round and takes A->C; the next round C->A fires for it, and then A->C
        # is off (x0 = 0) and A->B too (x1 = 0)
        assert [fam.mode_names[i] for i in fam.mode_index] == ["B", "A"], kernel
        assert [(j.instance, j.edge) for j in fam.jumps] == [(0, "A->B"), (1, "A->C"),
                                                            (1, "C->A")]
        assert len(calls) == 1  # C was empty in round 1: its guard only ran in round 2


class _NaNSource(Block):
    def __init__(self):
        super().__init__("src", outputs={"g": (3, 1)})

    def output(self, t):
        self.y["g"] = np.array([[1.0], [np.nan if t > 0.02 else 1.0], [1.0]])


def test_a_nan_is_blamed_on_the_block_that_made_it_not_on_its_consumer():
    def g(t, x, u):
        return u["g"][:, 0]

    for kernel in ("c", "numpy"):
        fam = HybridFamily("fam", 3, ["A", "B"], [Edge("A", "B", g)], "A",
                           inputs={"g": (3, 1)}, feedthrough=True, kernel=kernel)
        d = Diagram([_NaNSource(), fam])
        d.connect("src.g", "fam.g")
        with pytest.raises(SimulationError, match=r"block 'src' set output 'g' to a non-finite "
                                                  r"value at index \(1, 0\) at t = 0.03 s") as e:
            Master(d, 0.01).run(0.1)
        assert e.value.block == "src" and len(e.value.trace) == 3


def test_rollback_on_the_compiled_blocks_equals_numpy():
    """get_state / set_state (event location's rollback) on the compiled paths."""
    rng = np.random.default_rng(9)
    mpc, tube = _designs()
    topo = build_topology("ring", 5, [0], 1.0)
    makers = [lambda k: PositionLayer("l", instances=5, observer_bandwidth=5.0, kernel=k),
              lambda k: ConsensusLaw("law", topo, 1.0, 2.0, array_ports=True, kernel=k),
              lambda k: attitude_switch("s", mpc, tube, 0.01, eps=0.02, instances=5,
                                        kernel=k)]
    feeds = [lambda: {"accel": rng.normal(0, 3, (5, 3)), "state": rng.normal(0, .3, (5, 12)),
                      "psi_ref": rng.normal(0, 1, 1)},
             lambda: {"state": rng.normal(0, 1, (5, 12)), "reference": rng.normal(0, 1, 9)},
             lambda: {"x": rng.normal(0, 0.02, (5, 6))}]
    for make, feed in zip(makers, feeds):
        c, n = _twins(make)
        inputs = [feed() for _ in range(12)]
        outs = []
        for b in (c, n):
            b.initialize(0.0)
            for k, u in enumerate(inputs[:6]):
                b.u.update({p: v.copy() for p, v in u.items()})
                b.output(k * 0.01)
                b.do_step(k * 0.01, 0.01)
            snap = b.get_state()
            for k, u in enumerate(inputs[6:]):  # advance, roll back, advance again
                b.u.update({p: v.copy() for p, v in u.items()})
                b.output((6 + k) * 0.01)
                b.do_step((6 + k) * 0.01, 0.01)
            b.set_state(snap)
            seen = []
            for k, u in enumerate(inputs[6:]):
                b.u.update({p: v.copy() for p, v in u.items()})
                b.output((6 + k) * 0.01)
                seen.append({p: np.array(v, dtype=float) for p, v in b.y.items()})
                b.do_step((6 + k) * 0.01, 0.01)
            outs.append(seen)
        for a, b in zip(*outs):
            for p in a:
                np.testing.assert_allclose(a[p], b[p], rtol=0, atol=TOL)


def test_the_tube_nominal_state_is_flushed_to_zero_before_subnormals():
    """The nominal system converges geometrically to 0; both paths flush it below TINY,
    so a long stay in the tube never computes on subnormal numbers (~100x slower)."""
    from components.control.tube import TINY

    _, tube = _designs()
    c, n = _twins(lambda k: TubeController("t", tube, instances=2, period=0.01, kernel=k))
    for b in (c, n):
        b.initialize(0.0)
        for k in range(6000):  # it shrinks about 1e-16 times in 500 steps
            b.u["x"] = np.full((2, 6), 1e-3) if k == 0 else np.zeros((2, 6))
            b.output(k * 0.01)
        tiny = np.abs(np.hstack([b.z, b.v]))
        assert not ((tiny > 0) & (tiny < TINY)).any()
        assert (b.z == 0).all() and (b.v == 0).all()
    np.testing.assert_array_equal(c.y["u"], n.y["u"])


def test_inf_norm_guard_in_the_compiled_round_equals_its_numpy_call():
    """The round computes InfNormGuard rows itself; values, jumps (with the guard values
    recorded) and the NaN error match the numpy round, and bad columns are refused."""
    from automaton.family import InfNormGuard

    rng = np.random.default_rng(11)
    g = InfNormGuard("x", (1, 4), 0.5)
    X = rng.normal(0, 0.5, (6, 5))
    np.testing.assert_array_equal(g(0.0, None, {"x": X}), np.abs(X[:, 1:4]).max(axis=1) - 0.5)
    fams = [HybridFamily("f", 6, ["A", "B"], [Edge("A", "B", g, hysteresis=0.05),
                                               Edge("B", "A", g, -1, dwell=0.02)], "A",
                         inputs={"x": (6, 5)}, feedthrough=True, kernel=k) for k in ("c", "numpy")]
    assert fams[0]._norm_ids == {id(g)}
    for f in fams:
        f.initialize(0.0)
    for k in range(60):
        X = rng.normal(0, 0.5, (6, 5))
        for f in fams:
            f.u["x"] = X.copy()
            f.settle(k * 0.01)
        np.testing.assert_array_equal(fams[0].mode_index, fams[1].mode_index)
    c, n = ([(j.t, j.instance, j.edge, j.j, j.guard) for j in f.jumps] for f in fams)
    assert c == n and len(n) > 20
    for f in fams:
        f.u["x"] = np.where(np.arange(5) == 2, np.nan, 0.0) * np.ones((6, 1))
        with pytest.raises(SimulationError, match=r"the guard of edge '(A->B|B->A)' is NaN"):
            f.settle(1.0)
    with pytest.raises(ParameterError, match=r"`columns` must be \(lo, hi\) with 0 <= lo < hi; "
                                             r"got \(3, 3\)"):
        InfNormGuard("x", (3, 3), 0.1)
