"""The master's seam for compiled whole-run loops (``register_loop``): a loop that runs
the master's own passes inside ``advance`` gives the master's trace, whatever the
recording (thinned, float32, streamed in chunks), with a failure, a termination or a
stop request; and the calls' ends (``_chunk_end``) never overfill a stream's buffer."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import Diagram, Master, SimulationError, Trace, master
from hycosim.studies.examples import bouncing_ball
from hypothesis import given, settings
from hypothesis import strategies as st

from .test_trace_stream import _Ramp, _same


class _PassesLoop:
    """A 'compiled' loop written with the master's own passes (the reference)."""

    name = "passes"

    def __init__(self):
        self.calls = 0

    def advance(self, run, k0, k1, step_first, row):
        self.calls += 1
        m, p = run.master, run.passes
        recorded, k = 0, k0 - 1
        # the samples before the step being made (a failed step's partial trace)
        before = run.n_rec - (1 if step_first and run.recorded(k0 - 1) else 0)
        try:
            if step_first:
                p.step(k0 - 1, m.t0 + (k0 - 1) * m.step, m.step)
            for k in range(k0, k1 + 1):
                t = m.t0 + k * m.step
                before = run.n_rec + recorded
                p.output(k, t)
                if run.recorded(k):
                    for arr, y, port in run.rec:
                        arr[row] = y[port]
                    for a, marr, jarr in run.autos:
                        marr[row], jarr[row] = a.mode_index, a.jump_count
                    row += 1
                    recorded += 1
                if k == k1:
                    break
                p.step(k, t, m.step)
        except BaseException:
            run.k, run.t = k, m.t0 + k * m.step
            run.n_rec += recorded
            run.before = before
            raise
        return recorded


@pytest.fixture
def passes_loop(monkeypatch):
    loop = _PassesLoop()
    monkeypatch.setattr(master, "_LOOPS", [lambda run: loop if run.master.stream_chunk != 0
                                           else None])
    monkeypatch.setattr(master, "_FAST_STEPS", 5)  # many calls, growing
    return loop


@pytest.mark.parametrize("kw", [{}, {"record_every": 7}, {"record_dtype": "float32"},
                                {"stream_chunk": 3}, {"stream_chunk": 4, "record_every": 3}])
def test_a_loop_of_the_masters_passes_gives_its_trace(tmp_path, monkeypatch, kw):
    if "stream_chunk" in kw:
        kw = {**kw, "stream_to": tmp_path / "s.npz"}

    def run():
        return Master(Diagram([bouncing_ball.build("sampled")]), 1e-3, **kw).run(1.5)

    ref = run()
    loop = _PassesLoop()
    monkeypatch.setattr(master, "_LOOPS", [lambda r: loop])
    monkeypatch.setattr(master, "_FAST_STEPS", 5)
    tr = run()
    assert tr.meta.pop("compiled_loop") == "passes" and loop.calls > 3
    _same(ref, tr)
    if "stream_to" in kw:
        _same(ref, Trace.load_npz(tmp_path / "s.npz"))


@pytest.mark.parametrize("stream", [False, True])
def test_failures_and_terminations_through_the_seam(tmp_path, monkeypatch, stream):
    kw = {"stream_to": tmp_path / "s.npz", "stream_chunk": 4} if stream else {}

    def run(stop: bool):
        m = Master(Diagram([_Ramp(t_bad=0.55, stop=stop)]), 0.05, **kw)
        if stop:
            return m.run(2.0)
        with pytest.raises(SimulationError, match="the ramp broke") as err:
            m.run(2.0)
        return err.value.trace

    refs = [run(False), run(True)]
    loop = _PassesLoop()
    monkeypatch.setattr(master, "_LOOPS", [lambda r: loop])
    monkeypatch.setattr(master, "_FAST_STEPS", 3)
    for ref, got in zip(refs, [run(False), run(True)], strict=True):
        got.meta.pop("compiled_loop", None)
        _same(ref, got)


def test_a_stop_request_ends_the_run_at_a_calls_end(monkeypatch):
    loop = _PassesLoop()
    monkeypatch.setattr(master, "_LOOPS", [lambda r: loop])
    monkeypatch.setattr(master, "_FAST_STEPS", 4)
    blk = _Ramp()
    m = Master(Diagram([blk]), 0.1)
    orig = blk.output

    def output(t):
        if t >= 0.5:
            m.request_stop()
        orig(t)
    blk.output = output  # type: ignore[method-assign]
    tr = m.run(10.0)
    assert tr.meta["stopped"] and tr.meta["end"]["reason"] == "stop requested"
    # the first call ran steps 0..3, the second 4..11: it ends there, its sample kept
    assert len(tr) == 12 and tr.t[-1] == pytest.approx(1.1)
    assert np.array_equal(tr["ramp.y"][:, 0], tr.t)


def test_register_loop_adds_a_factory_once(monkeypatch):
    monkeypatch.setattr(master, "_LOOPS", [])

    def factory(run):
        return None
    master.register_loop(factory)
    master.register_loop(factory)
    assert master._LOOPS == [factory]
    tr = Master(Diagram([_Ramp()]), 0.1).run(1.0)  # declined: the master's own loop
    assert "compiled_loop" not in tr.meta and len(tr) == 11


@settings(max_examples=300, deadline=None)
@given(k0=st.integers(0, 200), room=st.integers(1, 40), every=st.integers(1, 9),
       extra=st.integers(0, 300), most=st.integers(1, 100))
def test_a_calls_end_never_overfills_the_buffer(k0, room, every, extra, most):
    n_steps = k0 + extra
    k1 = master._chunk_end(k0, room, every, n_steps, most)
    rec = [k for k in range(k0, n_steps + 1) if k % every == 0 or k == n_steps]
    inside = [k for k in rec if k <= k1]
    assert k0 <= k1 <= n_steps and k1 - k0 < most
    assert len(inside) <= room or (k1 == k0 and len(inside) == 1)
    # the call is as long as it may be: one step more would break a bound
    if k1 < n_steps and k1 - k0 + 1 < most:
        assert len([k for k in rec if k <= k1 + 1]) > room
