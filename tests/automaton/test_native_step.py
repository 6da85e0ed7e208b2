"""The native macro step (D33, :mod:`automaton.chain`): a master that runs its steps
after the first as native calls gives the trace of the Python steps (and of the numpy
kernels, to 1e-9), its events, counts and errors; Python blocks run where they are."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import Block, Diagram, Master
from hycosim.automaton.blocks import Constant
from hycosim.automaton.exceptions import SimulationError
from hycosim.components.quadrotor.plant import QuadrotorFleet
from hycosim.studies.builder import build
from hycosim.studies.scenario import load_scenario

TOL = 1e-9
LAWS = ("constraint", "disturbance", "random")


def _run(sc, native: bool, seeds=(1, 2)):
    d, info = build(sc, seeds=list(seeds))
    m = Master(d, sc.dt, record=info.record, native=native)
    return m.run(sc.duration), info, m


def _controllers(info):
    out = []
    for b in info.controllers:
        out += list(getattr(b, "controllers", {}).values()) or [b]
    return out


@pytest.mark.parametrize("scenario,kind", [
    ("paper-noise", "hybrid"),        # the switch's jumps: the round's handler
    ("regime-bounds", "tube"),        # refused instances' QPs, projections
    ("regime-bounds", "mpc"),
    ("paper-fault", "mpc"),           # the mixer's efficiency table rebound at the fault
    ("regime-mismatch", "hybrid"),    # a delay and a lagged mixer: Python in the middle
    ("paper-maneuver", "pd"),         # a sine and a sum; the numpy feedback in the middle
    ("paper-bursts", "lqr"),          # a sampled Python source
    ("regime-worst-case", "mpc"),     # state bounds, softened plans
    ("regime-bounds", "constraint"),  # switching laws: their guards in Python, then the round
    ("regime-mismatch", "disturbance"),
    ("paper-noise", "random"),
])
def test_native_steps_give_the_python_trace(scenario, kind):
    law = {"controller.hybrid.switching": kind} if kind in LAWS else {}
    sc = load_scenario(scenario, {"duration": 2.0, "controller.kind": "hybrid" if law else kind,
                                  **law})
    (py, info_p, m_p), (nat, info_n, m_n) = (_run(sc, False), _run(sc, True))
    assert m_p.native_steps == 0 and m_n.native_steps == len(nat.t) - 1
    assert py.signals.keys() == nat.signals.keys() and np.array_equal(py.t, nat.t)
    for name, a in py.signals.items():
        assert np.max(np.abs(a - nat.signals[name])) <= TOL, name
    for name in py.modes:
        assert np.array_equal(py.modes[name], nat.modes[name])
        assert np.array_equal(py.jump_counts[name], nat.jump_counts[name])
    assert [(j.t, j.instance, j.edge, j.guard) for j in py.jumps] == \
        [(j.t, j.instance, j.edge, j.guard) for j in nat.jumps]
    for a, b in zip(_controllers(info_p), _controllers(info_n), strict=True):
        assert np.array_equal(a.counts, b.counts)
        assert a.events == b.events
        assert np.array_equal(getattr(a, "projected", 0), getattr(b, "projected", 0))


def test_native_steps_equal_the_numpy_kernels(monkeypatch):
    """The scaling benchmark's ring (16 agents, noise from t = 0): compiled native steps
    against every block's numpy path, to 1e-9."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "scaling", Path(__file__).resolve().parents[2] / "studies" / "benchmarks" / "scaling.py")
    scaling = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scaling)
    sc = scaling.scenario(16, 1.0)
    d, info = build(sc)
    m = Master(d, sc.dt, record=info.record)
    nat = m.run(sc.duration)
    assert m.native_steps == len(nat.t) - 1
    monkeypatch.setenv("HYCOSIM_KERNEL", "numpy")
    d, info = build(sc)
    m = Master(d, sc.dt, record=info.record)
    ref = m.run(sc.duration)
    assert m.native_steps == 0
    for name, a in ref.signals.items():
        assert np.max(np.abs(a - nat.signals[name])) <= TOL * max(1.0, np.max(np.abs(a))), name


def test_the_state_sync_after_the_run_is_the_python_state():
    """After a native run every block's Python state is the Python run's: a second run of
    the same master (which re-initialises) and get_state agree."""
    sc = load_scenario("paper-noise", {"duration": 1.0})
    d1, i1 = build(sc, seeds=[3])
    d2, i2 = build(sc, seeds=[3])
    m1, m2 = Master(d1, sc.dt, record=i1.record, native=False), \
        Master(d2, sc.dt, record=i2.record, native=True)
    m1.run(sc.duration)
    m2.run(sc.duration)
    for name in ("plant", "law", "layer"):
        s1, s2 = d1.blocks[name].get_state(), d2.blocks[name].get_state()
        a, b = (np.concatenate([np.ravel(np.asarray(x, dtype=float)) for x in
                                (s if isinstance(s, tuple) else (s,)) if x is not None])
                for s in (s1, s2))
        assert np.array_equal(a, b), name
    for name in ("plant", "err", "ctrl", "mixer"):
        for port, v in d1.blocks[name].y.items():
            assert np.array_equal(v, d2.blocks[name].y[port]), (name, port)
    assert np.array_equal(m1.run(0.5)["state"], m2.run(0.5)["state"])  # again, from t0


class _Poison(Block):
    """A source that gives ``value`` from ``t_bad`` on (1 before)."""

    def __init__(self, name, shape, t_bad, value):
        super().__init__(name, outputs={"out": shape})
        self.t_bad, self.value, self.shape = t_bad, value, shape

    def output(self, t):
        self.y["out"] = np.full(self.shape, self.value if t >= self.t_bad - 1e-12 else 0.0)


def _plant_loop(t_bad: float, value: float, native: bool, every: int = 1):
    n = 3
    d = Diagram([QuadrotorFleet("plant", n, array_ports=True, x0=np.zeros((n, 12))),
                 Constant("f_t", np.full(n, 19.62)), _Poison("tau", (n, 3), t_bad, value)])
    d.connect("tau.out", "plant.torque")
    for port in ("noise", "disturbance"):
        d.add(_Poison(f"zero_{port}", (n, 3), 1e9, 0.0))
        d.connect(f"zero_{port}.out", f"plant.{port}")
    d.add(_Poison("ft", (n, 1), 1e9, 0.0))
    d.connect("ft.out", "plant.f_t")
    m = Master(d, 0.01, native=native, record_every=every)
    with pytest.raises(SimulationError) as err:
        m.run(0.2)
    return err.value, m


def test_a_non_finite_state_fails_as_the_python_step_does():
    """The plant's step op returns 'bad': its handler raises the Python step's error
    (the block, the port, the index, the time) and the partial trace is the same."""
    got = [_plant_loop(0.05, 1e300, native) for native in (False, True)]  # finite: the state
    (e_py, _), (e_nat, m_nat) = got
    assert m_nat.native_steps > 0
    assert str(e_nat) == str(e_py) and "became non-finite in the step from t = 0.05" in str(e_py)
    assert (e_nat.t, e_nat.block, e_nat.port, e_nat.index) == \
        (e_py.t, e_py.block, e_py.port, e_py.index)
    assert np.array_equal(e_nat.trace["plant.state"], e_py.trace["plant.state"])


def test_a_non_finite_output_is_named_by_the_precise_check():
    """A NaN from a Python source reaching native blocks: the native finite check stops
    and the master's precise check names the first bad output, as in Python."""
    sc = load_scenario("paper-noise", {"duration": 0.3})
    errors = []
    for native in (False, True):
        d, info = build(sc, seeds=[1])
        bad = _Poison("push_bad", (4, 3), 0.1, np.nan)
        d.blocks["push"].output = lambda t, b=d.blocks["push"], p=bad: (
            p.output(t), b.y.__setitem__("out", p.y["out"]))
        m = Master(d, sc.dt, record=info.record, native=native)
        with pytest.raises(SimulationError) as err:
            m.run(sc.duration)
        errors.append(err.value)
    assert str(errors[0]) == str(errors[1]) and errors[0].block == "push"


def test_a_stop_request_ends_between_macro_steps():
    """request_stop from a Python source: the run ends after that step's sample, as the
    Python steps end it."""
    sc = load_scenario("paper-noise", {"duration": 1.0})
    traces = []
    for native in (False, True):
        d, info = build(sc, seeds=[1])
        m = Master(d, sc.dt, record=info.record, native=native)
        ref = d.blocks["reference"]
        f = ref.output

        def stop_at(t, f=f, m=m):
            f(t)
            if t >= 0.37 - 1e-12:
                m.request_stop()

        ref.output = stop_at
        traces.append(m.run(sc.duration))
    a, b = traces
    assert a.meta["stopped"] and b.meta["stopped"] and np.array_equal(a.t, b.t)
    assert np.array_equal(a["state"], b["state"])


def test_native_steps_only_where_they_apply(monkeypatch):
    """Off by choice, for the numpy kernels, for another scheme, or with
    the runner switched off alone (HYCOSIM_KERNEL_OFF=chain)."""
    sc = load_scenario("paper-noise", {"duration": 0.2})
    d, info = build(sc, seeds=[1])
    for kw in ({"native": False}, {"scheme": "jacobi"}):
        m = Master(d, sc.dt, record=info.record, **kw)
        m.run(sc.duration)
        assert m.native_steps == 0, kw
    monkeypatch.setenv("HYCOSIM_KERNEL_OFF", "chain")
    m = Master(d, sc.dt, record=info.record)
    m.run(sc.duration)
    assert m.native_steps == 0



def _thinned(sc, every: int, **kw):
    d, info = build(sc, seeds=[1, 2])
    m = Master(d, sc.dt, record=info.record, record_every=every, **kw)
    return m.run(sc.duration), m


@pytest.mark.parametrize("kernels", ["compiled", "numpy"])
@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("every", [1, 2, 7, 100, 1000])
def test_a_thinned_trace_is_the_full_traces_samples(monkeypatch, kernels, dtype, every):
    """record_every = K and float32 keep the native steps (compiled kernels) and record
    exactly the full float64 recording's samples at steps 0, K, 2K ... and the last (200
    steps: 7 and 1000 leave the last step off the multiples), each rounded to float32 as
    numpy rounds it: signals, modes and jump counters, with the same jumps; on the numpy
    kernels (Python steps) the same."""
    if kernels == "numpy":
        monkeypatch.setenv("HYCOSIM_KERNEL", "numpy")
    sc = load_scenario("paper-noise", {"duration": 2.0,  # the switch jumps (23 times)
                                       "controller.hybrid.switching": "random"})
    n = round(sc.duration / sc.dt)
    full, m_full = _thinned(sc, 1)
    thin, m_thin = _thinned(sc, every, record_dtype=dtype)
    assert m_thin.native_steps == m_full.native_steps == (n if kernels == "compiled" else 0)
    steps = sorted({*range(0, n + 1, every), n})
    assert thin.meta.get("record_every", 1) == every and len(thin.t) == len(steps)
    assert np.array_equal(thin.t, full.t[steps])
    assert thin.signals.keys() == full.signals.keys()
    for name, a in full.signals.items():
        assert thin.signals[name].dtype == dtype, name
        assert np.array_equal(thin.signals[name], a[steps].astype(dtype)), name
    assert full.jumps and thin.jumps == full.jumps
    for name in full.modes:
        assert np.array_equal(thin.modes[name], full.modes[name][steps])
        assert np.array_equal(thin.jump_counts[name], full.jump_counts[name][steps])


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_a_thinned_streamed_native_run_equals_the_python_one(tmp_path, dtype):
    """Thinned and streamed in chunks of 3 samples: the native steps' trace and file are
    the Python steps' thinned trace in memory."""
    from hycosim.automaton.trace import Trace

    sc = load_scenario("paper-noise", {"duration": 0.5})
    ref, _ = _thinned(sc, 4, native=False, record_dtype=dtype)
    tr, m = _thinned(sc, 4, stream_to=tmp_path / "s.npz", stream_chunk=3,
                     record_dtype=dtype)
    assert m.native_steps == round(sc.duration / sc.dt) and len(tr.t) == 14
    _same_trace(ref, tr)
    _same_trace(ref, Trace.load_npz(tmp_path / "s.npz"))


@pytest.mark.parametrize("every", [3, 5])
def test_a_thinned_native_run_fails_as_the_python_steps_do(every):
    """A non-finite state in a thinned run, in the step from step 5 (whose sample is
    recorded or not): the native steps' error and partial trace are the Python steps',
    the samples of the steps before it."""
    (e_py, _), (e_nat, m_nat) = (_plant_loop(0.05, 1e300, native, every)
                                 for native in (False, True))
    assert m_nat.native_steps > 0 and str(e_nat) == str(e_py)
    assert np.allclose(e_py.trace.t, 0.01 * np.arange(0, 5, every), rtol=0, atol=1e-12)
    assert np.array_equal(e_nat.trace.t, e_py.trace.t)
    assert np.array_equal(e_nat.trace["plant.state"], e_py.trace["plant.state"])


def _plant(d) -> QuadrotorFleet:
    return next(b for b in d.blocks.values() if isinstance(b, QuadrotorFleet))


def test_a_replaced_python_step_keeps_its_block_in_python(monkeypatch):
    """A plant whose do_step is patched (on its class or its instance) or replaced by a
    subclass is stepped by that Python at every step, the other blocks natively, and the
    trace is the Python steps' one; an unpatched plant, or a subclass that keeps the
    methods, steps natively: its Python step (the twin's ``step``) runs only at the first
    step."""
    sc = load_scenario("paper-noise", {"duration": 0.3})
    n = round(sc.duration / sc.dt)
    ref, _, _ = _run(sc, False, seeds=[1])
    step = QuadrotorFleet.do_step
    seen: list[float] = []

    def counted(self, t, h):
        seen.append(t)
        step(self, t, h)

    class Traced(QuadrotorFleet):
        do_step = counted

    class Plain(QuadrotorFleet):
        pass

    def run(patch: str):
        seen.clear()
        d, info = build(sc, seeds=[1])
        plant = _plant(d)
        twin_steps: list[float] = []
        twin = plant._k.step
        plant._k.step = lambda *a: (twin_steps.append(a[-2]), twin(*a))[1]
        if patch == "class":
            monkeypatch.setattr(QuadrotorFleet, "do_step", counted)
        elif patch == "instance":
            plant.do_step = lambda t, h: counted(plant, t, h)  # type: ignore[method-assign]
        elif patch in ("subclass", "plain"):
            plant.__class__ = Traced if patch == "subclass" else Plain
        m = Master(d, sc.dt, record=info.record)
        tr = m.run(sc.duration)
        monkeypatch.undo()
        assert np.array_equal(tr["state"], ref["state"]), patch
        assert m.native_steps == n, patch  # the other blocks natively
        return len(twin_steps)

    for patch in ("class", "instance", "subclass"):
        assert run(patch) == n and len(seen) == n, patch
    for patch in ("none", "plain"):
        assert run(patch) == 1 and seen == [], patch


def _same_trace(a, b) -> None:
    assert np.array_equal(np.asarray(a.t), np.asarray(b.t))
    assert list(a.signals) == list(b.signals)
    for name in a.signals:
        assert np.array_equal(np.asarray(a.signals[name]), np.asarray(b.signals[name])), name
    for name in a.modes:
        assert np.array_equal(np.asarray(a.modes[name]), np.asarray(b.modes[name]))
        assert np.array_equal(np.asarray(a.jump_counts[name]),
                              np.asarray(b.jump_counts[name]))
    assert a.jumps == b.jumps


@pytest.mark.parametrize("chunk", [1, 7, 40, 64])
def test_a_streamed_run_steps_natively_and_equals_the_in_memory_one(tmp_path, chunk):
    """Streamed (chunks that split the run anywhere, the last one partial), the native
    steps record into the stream's buffers: the trace and its file are the Python steps'
    trace in memory, bit for bit."""
    import zipfile

    from hycosim.automaton.trace import Trace
    from hycosim.automaton.trace_stream import StoredArray

    sc = load_scenario("paper-noise", {"duration": 0.5})
    ref, _, _ = _run(sc, False, seeds=[1])
    d, info = build(sc, seeds=[1])
    path = tmp_path / "s.npz"
    m = Master(d, sc.dt, record=info.record, stream_to=path, stream_chunk=chunk)
    tr = m.run(sc.duration)
    assert m.native_steps == len(ref.t) - 1 and isinstance(tr["state"], StoredArray)
    assert tr.meta["stream"]["chunk_samples"] == min(chunk, len(ref.t))
    _same_trace(ref, tr)
    with zipfile.ZipFile(path) as z:
        assert z.testzip() is None
    _same_trace(ref, Trace.load_npz(path))


@pytest.mark.parametrize("kind", ["stopped", "failed"])
def test_a_streamed_native_run_that_ends_early_keeps_the_python_trace(tmp_path, kind):
    """A stop request, or a non-finite output caught by the native check, in a streamed
    native run: the trace (or the error's partial trace) and its file are the in-memory
    Python run's."""
    sc = load_scenario("paper-noise", {"duration": 1.0})
    out = []
    for native, path in ((False, None), (True, tmp_path / f"{kind}.npz")):
        d, info = build(sc, seeds=[1])
        m = Master(d, sc.dt, record=info.record, native=native, stream_to=path,
                   stream_chunk=5)
        if kind == "stopped":
            ref = d.blocks["reference"]

            def stop_at(t, f=ref.output, m=m):
                f(t)
                if t >= 0.37 - 1e-12:
                    m.request_stop()

            ref.output = stop_at
            out.append((m.run(sc.duration), m))
        else:
            bad = _Poison("push_bad", (4, 3), 0.41, np.nan)
            d.blocks["push"].output = lambda t, b=d.blocks["push"], p=bad: (
                p.output(t), b.y.__setitem__("out", p.y["out"]))
            with pytest.raises(SimulationError) as err:
                m.run(sc.duration)
            out.append((err.value.trace, m))
    (a, _), (b, m) = out
    assert m.native_steps > 0 and 30 < len(a.t) < 50
    _same_trace(a, b)


def test_a_recorded_copy_copies_values_not_bytes():
    """A recorded row is copied natively from float64 into float64 or (narrowed) float32;
    any other pair of types is refused (the run steps in Python, which converts)."""
    from hycosim.automaton.chain import Copy

    assert not Copy(np.zeros(3), np.zeros((2, 3)), True).narrow
    assert Copy(np.zeros(3), np.zeros((2, 3), dtype=np.float32), True).narrow
    for src, dst in ((np.zeros(3, dtype=np.int64), np.zeros((2, 3))),
                     (np.zeros(3, dtype=np.int32), np.zeros((2, 3), dtype=np.float32)),
                     (np.zeros(3, dtype=np.float32), np.zeros((2, 3)))):
        with pytest.raises(ValueError, match=f"cannot copy shape \\(3,\\) {src.dtype}"):
            Copy(src, dst, True)
