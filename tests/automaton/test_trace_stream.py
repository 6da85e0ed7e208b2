"""Traces that stream (``Master(stream_to=...)``, automaton/trace_stream.py): the file is
a valid ``.npz`` equal to the in-memory trace, for completed, stopped, failed and
terminated runs; stored arrays index as numpy does; saving amends or copies; bad input."""

from __future__ import annotations

import json
import pickle
import zipfile

import numpy as np
import pytest
from hycosim.automaton import (
    Block,
    Diagram,
    Master,
    ParameterError,
    SimulationError,
    Trace,
    trace_stream,
)
from hycosim.automaton.exceptions import SimulationTerminated
from hycosim.automaton.jsonsafe import json_default as _jsonable
from hycosim.automaton.trace_stream import NpzStore, StoredArray
from hycosim.studies.examples import bouncing_ball


class _Ramp(Block):
    """Outputs (t, 2t, ...) of width ``n``; fails or stops at ``t_bad``."""

    def __init__(self, n: int = 3, t_bad: float = np.inf, stop: bool = False):
        super().__init__("ramp", outputs={"y": n}, feedthrough=False)
        self.n, self.t_bad, self.stop = n, t_bad, stop

    def output(self, t):
        if t >= self.t_bad and not self.stop:
            raise RuntimeError("the ramp broke")
        self.y["y"] = t * np.arange(1.0, self.n + 1)

    def do_step(self, t, h):
        if self.stop and t + h >= self.t_bad:
            self.y["y"] = (t + h / 2) * np.arange(1.0, self.n + 1)
            raise SimulationTerminated("the ramp is done", t=t + h / 2, block=self.name,
                                       reason="terminated")


def _same(a: Trace, b: Trace) -> None:
    """Equal traces: every array bit for bit, the jumps, labels and the meta (but the
    wall time and the stream's own entry)."""
    assert np.array_equal(a.t, b.t)
    assert list(a.signals) == list(b.signals) and list(a.modes) == list(b.modes)
    for n in a.signals:
        assert np.array_equal(np.asarray(a.signals[n]), np.asarray(b.signals[n])), n
        assert np.asarray(a.signals[n]).dtype == np.asarray(b.signals[n]).dtype
    for n in a.modes:
        assert np.array_equal(np.asarray(a.modes[n]), np.asarray(b.modes[n]))
        assert np.array_equal(np.asarray(a.jump_counts[n]), np.asarray(b.jump_counts[n]))
    assert a.jumps == b.jumps and a.mode_names == b.mode_names
    assert (a.labels, a.units, a.fleets) == (b.labels, b.units, b.fleets)
    drop = ("wall_time_s", "stream", "compiled_loop")
    assert {k: v for k, v in a.meta.items() if k not in drop} == \
        {k: v for k, v in b.meta.items() if k not in drop}


def _valid(path) -> None:
    with zipfile.ZipFile(path) as z:
        assert z.testzip() is None  # every member's CRC-32 checks


@pytest.mark.parametrize("semantics", ["sampled", "located"])
def test_a_streamed_run_equals_the_in_memory_one(tmp_path, semantics):
    def run(**kw):
        d = Diagram([bouncing_ball.build(semantics)])
        return Master(d, 1e-3, event_location=semantics == "located", **kw).run(3.0)

    ref = run()
    assert len(ref.jumps) >= 5  # the ball bounces: modes and jumps are streamed too
    path = tmp_path / "ball.npz"
    tr = run(stream_to=path, stream_chunk=7)  # 3001 samples: 428 chunks and a part
    assert isinstance(tr["ball.x"], StoredArray) and isinstance(tr.t, np.ndarray)
    assert tr.meta["stream"] == {"path": str(path), "chunk_samples": 7}
    _same(ref, tr)
    _valid(path)
    _same(ref, Trace.load_npz(path))
    _same(ref, Trace.load_npz(path, lazy=True))
    with np.load(path) as z:  # numpy reads it as any npz
        assert np.array_equal(z["ball.x"], ref["ball.x"])


def test_a_trace_below_stream_above_stays_in_memory(tmp_path):
    path = tmp_path / "small.npz"
    d = Diagram([_Ramp()])
    m = Master(d, 0.1, stream_to=path, stream_above=10_000)
    assert m.trace_nbytes(1.0) == 11 * 3 * 8
    tr = m.run(1.0)
    assert isinstance(tr["ramp.y"], np.ndarray) and "stream" not in tr.meta
    assert not path.exists()
    tr = Master(d, 0.1, stream_to=path, stream_above=263).run(1.0)  # 264 bytes: streams
    assert isinstance(tr["ramp.y"], StoredArray) and path.exists()


def _short_run(kind: str, t_bad: float, **kw) -> Trace:
    """A run that fails, is terminated by its block, or is asked to stop, at ``t_bad``."""
    blk = _Ramp(t_bad=np.inf if kind == "stopped" else t_bad, stop=kind == "terminated")
    m = Master(Diagram([blk]), 0.05, **kw)
    if kind == "stopped":
        orig = blk.do_step

        def do_step(t, h):
            if t >= t_bad:
                m.request_stop()
            orig(t, h)
        blk.do_step = do_step  # type: ignore[method-assign]
    if kind == "failed":
        with pytest.raises(SimulationError, match="the ramp broke") as err:
            m.run(2.0)
        return err.value.trace
    return m.run(2.0)


@pytest.mark.parametrize("chunk", [1, 4, 11, 50])
@pytest.mark.parametrize("kind", ["failed", "terminated", "stopped"])
def test_stopped_failed_and_terminated_runs_shrink_the_file_in_place(tmp_path, chunk, kind):
    ref = _short_run(kind, 0.55)
    path = tmp_path / f"{kind}-{chunk}.npz"
    tr = _short_run(kind, 0.55, stream_to=path, stream_chunk=chunk)
    assert len(ref) < 41 and len(tr) == len(ref)
    if kind == "terminated":  # a last sample at the termination time
        assert tr.t[-1] == pytest.approx(0.525) and tr.meta["end"]["reason"] == "terminated"
    _same(ref, tr)
    _valid(path)
    _same(ref, Trace.load_npz(path))


def test_stored_arrays_index_as_numpy_does(tmp_path, monkeypatch):
    monkeypatch.setattr(trace_stream, "PIECE_BYTES", 200)  # many pieces per read
    rng = np.random.default_rng(3)
    full = rng.normal(size=(37, 5, 4))
    store = NpzStore.create(tmp_path / "a.npz", {"x": (full.shape[1:], full.dtype)}, 37)
    for i in range(0, 37, 6):
        store.append({"x": full[i:i + 6]}, min(6, 37 - i))
    x = store.stored("x")
    idx = [(), (slice(None),), (slice(3, 30, 4),), (slice(None, None, -3), 1),
           (slice(None), slice(1, 4), slice(0, 2)), (5,), (-1, 2, 3), (Ellipsis, 2),
           (slice(None), [0, 3]), (slice(2, 9), [1, 4], [0, 3]), (slice(None), 1, [0, 2]),
           (slice(None), [1, 2], slice(None), None), (np.array([3, 1, 30]),),
           (full[:, 0, 0] > 0,), (slice(40, 50),), (slice(None), np.array([1, 1, 0]), 2),
           (slice(None), [0, 1], [2, 3])]
    for ix in idx:
        got, want = x[ix], full[ix]
        assert got.shape == want.shape and np.array_equal(got, want), ix
        if want.size and not np.shares_memory(want, full):  # numpy copied: laid out alike, so that
            assert got.strides == want.strides, ix  # reductions over them sum alike
    assert (x.shape, x.ndim, x.size, x.dtype, len(x)) == (full.shape, 3, full.size,
                                                          full.dtype, 37)
    assert np.array_equal(np.asarray(x), full) and np.array_equal(x + 1, full + 1)
    assert np.array_equal(2.0 * x, 2.0 * full) and x.max() == full.max()
    assert np.array_equal(np.diff(x, axis=0), np.diff(full, axis=0))
    assert np.array_equal(x.reshape(37, -1), full.reshape(37, -1))
    assert np.array_equal(x.head(4)[:], full[:4]) and x.head(99).shape == full.shape
    as32 = x.astype(np.float32)
    assert isinstance(as32, StoredArray) and np.array_equal(as32[:, 1], full[:, 1].astype(
        np.float32)) and as32[:, 1].dtype == np.float32
    back = pickle.loads(pickle.dumps(x))
    assert back.store is x.store and np.array_equal(back[2:5], full[2:5])
    with pytest.raises(AttributeError):
        x.not_an_array_attribute  # noqa: B018
    with pytest.raises(TypeError, match="0-d"):
        len(StoredArray(store, "x", (), full.dtype))


def test_saving_a_streamed_trace_amends_its_file_or_copies_it(tmp_path):
    path = tmp_path / "run.npz"
    tr = Master(Diagram([_Ramp(4)]), 0.1, stream_to=path, stream_chunk=3).run(2.0)
    ref = Trace.load_npz(path)
    tr.signals["extra"] = np.arange(21.0)  # new signals, labels and meta after the run
    tr.set_labels("ramp.y", ["a", "b", "c", "d"], "m")
    tr.meta["note"] = "amended"
    assert tr.save_npz(path) == path
    _valid(path)
    back = Trace.load_npz(path)
    _same(tr, back)
    assert back.labels["ramp.y"] == ["a", "b", "c", "d"] and back.meta["note"] == "amended"
    assert np.array_equal(back["ramp.y"], ref["ramp.y"])
    tr.signals.pop("extra")  # a signal dropped: left out of the directory
    tr.save_npz(path)
    assert "extra" not in Trace.load_npz(path).signals
    other = tmp_path / "copy"  # another path: a copy, piece by piece
    assert tr.save_npz(other) == tmp_path / "copy.npz"
    _valid(other.with_suffix(".npz"))
    _same(tr, Trace.load_npz(other.with_suffix(".npz")))
    short = tr.truncated(5)  # truncated reads the first rows into memory
    assert isinstance(short["ramp.y"], np.ndarray) and len(short) == 5
    lazy = Trace.load_npz(other.with_suffix(".npz"), lazy=True)
    lazy.signals["ramp.y"] = lazy.signals["ramp.y"].head(21)
    lazy.save_npz(other.with_suffix(".npz"))  # a file opened lazily amends too
    _same(tr, Trace.load_npz(other.with_suffix(".npz")))
    trace_stream.release(lazy)  # closed: a read opens it again
    assert np.array_equal(lazy["ramp.y"], tr["ramp.y"])


def test_saving_after_the_run_reuses_its_header_room_and_its_jumps_text(tmp_path, monkeypatch):
    # the run's end writes the header; a save after it (new labels: the CLI's) writes it
    # again over the first one's room, its jumps encoded once
    path = tmp_path / "ball.npz"
    d = Diagram([bouncing_ball.build("sampled")])
    tr = Master(d, 1e-3, stream_to=path, stream_chunk=50).run(2.0)
    assert len(tr.jumps) >= 3
    with zipfile.ZipFile(path) as z:
        first = z.getinfo("__trace__.npy").header_offset
    encoded = []
    real = json.dumps

    def counting(obj, *a, **kw):
        if isinstance(obj, list) and obj and isinstance(obj[0], dict) and "edge" in obj[0]:
            encoded.append(len(obj))
        return real(obj, *a, **kw)

    monkeypatch.setattr(json, "dumps", counting)  # the jumps' lists it is given
    tr.set_labels("ball.x", ["height", "speed"], "m")
    tr.meta["note"] = "saved"
    tr.save_npz(path)
    assert encoded == []  # the jumps' text of the run's end, reused
    with zipfile.ZipFile(path) as z:
        assert z.getinfo("t.npy").header_offset == first  # the old header's room
    _valid(path)
    back = Trace.load_npz(path)
    _same(tr, back)
    assert back.labels["ball.x"] == ["height", "speed"]
    with np.load(path) as z:  # the header numpy's save writes for this trace
        assert str(z["__trace__"]) == real(tr._header(), default=_jsonable)
    tr.jumps.append(tr.jumps[0])  # other jumps: encoded anew
    tr.save_npz(path)
    assert encoded == [len(tr.jumps)]
    _same(tr, Trace.load_npz(path))
    tr.meta["odd"] = trace_stream._JUMPS_MARK  # the mark itself in the header: the plain way
    tr.save_npz(path)
    _same(tr, Trace.load_npz(path))


def test_a_rerun_into_the_same_file_leaves_the_first_trace_readable(tmp_path):
    path = tmp_path / "run.npz"
    first = Master(Diagram([_Ramp(2)]), 0.1, stream_to=path).run(1.0)
    second = Master(Diagram([_Ramp(2)]), 0.1, stream_to=path).run(2.0)
    assert len(second) == 21 and np.array_equal(first["ramp.y"][:, 1], 2 * first.t)


def test_bad_stream_options_are_refused(tmp_path, monkeypatch):
    d = Diagram([_Ramp()])
    with pytest.raises(ParameterError, match=r"`stream_to` must be a path \(str or Path\) "
                                             r"or None; got 3"):
        Master(d, 0.1, stream_to=3)
    with pytest.raises(ParameterError, match=r"`stream_to` must be a path .*got ' '"):
        Master(d, 0.1, stream_to=" ")
    with pytest.raises(ParameterError, match=r"`stream_above` must be a non-negative int "
                                             r"\(bytes\); got -1"):
        Master(d, 0.1, stream_to=tmp_path / "x.npz", stream_above=-1)
    with pytest.raises(ParameterError, match=r"`stream_above` must be a non-negative int"):
        Master(d, 0.1, stream_above=True)
    with pytest.raises(ParameterError, match=r"`stream_chunk` must be a positive int"):
        Master(d, 0.1, stream_chunk=0)
    with pytest.raises(ParameterError, match=r"`stream_to` .*: its folder does not exist"):
        Master(d, 0.1, stream_to=tmp_path / "no" / "x.npz").run(1.0)
    import shutil
    from collections import namedtuple

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10, 10, 100))
    with pytest.raises(ParameterError, match=r"the trace needs .* GiB and its disk has .* "
                                             r"GiB free"):
        Master(d, 0.1, stream_to=tmp_path / "x.npz").run(1.0)
    monkeypatch.undo()

    class _Text(Block):
        def __init__(self):
            super().__init__("text", outputs={"s": 1})
            self.y["s"] = np.array(["x"], dtype=object)  # as an FMU's String port

        def output(self, t):
            self.y["s"] = np.array(["x"], dtype=object)

    with pytest.raises(ParameterError, match=r"`stream_to`: signal 'text.s' holds Python "
                                             r"objects"):
        Master(Diagram([_Text()]), 0.1, stream_to=tmp_path / "t.npz",
               check_outputs=False).run(1.0)
    with pytest.raises(ParameterError, match=r"`lazy` must be True or False; got 1"):
        Trace.load_npz(tmp_path / "x.npz", lazy=1)
    with pytest.raises(ParameterError, match=r"is not a readable hycosim .npz trace"):
        Trace.load_npz(tmp_path / "missing.npz", lazy=True)


def test_a_compressed_npz_loads_whole_even_when_lazy(tmp_path):
    tr = Master(Diagram([_Ramp()]), 0.1).run(1.0)
    tr.save_npz(tmp_path / "c.npz", compress=True)
    back = Trace.load_npz(tmp_path / "c.npz", lazy=True)
    assert isinstance(back["ramp.y"], np.ndarray)
    _same(tr, back)


def test_the_formation_streams_its_fleet_signals(tmp_path):
    from hycosim.studies.scenario import load_scenario
    from hycosim.studies.simulation import simulate_scenario

    sc = load_scenario("paper-noise", {  # a ring of 6, noise and push from the start
        "duration": 0.3, "formation.agents": 6, "formation.topology": "ring",
        "formation.leaders": [0], "formation.offsets": [[-1.5 * (i // 3), 1.5 * (i % 3), 0.0]
                                                       for i in range(6)],
        "disturbance.noise_start": 0.0, "disturbance.constant_start": 0.0})
    ref, s_ref, _ = simulate_scenario(sc, progress=False)
    tr, s_tr, _ = simulate_scenario(sc, progress=False, stream_to=tmp_path / "f.npz")
    assert isinstance(tr["state"], StoredArray) and isinstance(tr["mode"], StoredArray)
    assert (s_tr["recording"]["streamed"], s_ref["recording"]["streamed"]) == (True, False)
    assert s_tr["recording"]["chunk_samples"] == 31
    drop = ("wall_time_s", "recording")
    assert {k: v for k, v in s_ref.items() if k not in drop} == \
        {k: v for k, v in s_tr.items() if k not in drop}  # the summary, bit for bit
    tr.save_npz(tmp_path / "f.npz")
    _valid(tmp_path / "f.npz")
    _same(ref, Trace.load_npz(tmp_path / "f.npz"))
    assert np.array_equal(Trace.load_npz(tmp_path / "f.npz")["agent4.state"],
                          ref["agent4.state"])


def test_a_snapshot_mid_run_is_a_valid_file_and_the_run_still_ends_whole(tmp_path):
    path = tmp_path / "snap.npz"
    snaps: list[Trace] = []

    class _Snap(_Ramp):
        master: Master | None = None

        def output(self, t):
            super().output(t)
            if abs(t - 0.85) < 1e-9 and self.master is not None:  # as the hang watcher does
                snaps.append(self.master.snapshot())
                _valid(path)
                snaps.append(Trace.load_npz(path))

    ref = Master(Diagram([_Ramp()]), 0.05).run(2.0)
    blk = _Snap()
    m = blk.master = Master(Diagram([blk]), 0.05, stream_to=path, stream_chunk=4)
    tr = m.run(2.0)
    snap, on_disk = snaps
    assert snap.meta["end"]["reason"] == "no return" and len(snap) == len(on_disk) == 17
    assert np.array_equal(snap["ramp.y"], ref["ramp.y"][:17])
    assert np.array_equal(on_disk["ramp.y"], ref["ramp.y"][:17])
    _same(ref, tr)
    _valid(path)
    _same(ref, Trace.load_npz(path))


def test_an_uncompressed_npz_of_numpy_loads_lazily(tmp_path):
    tr = Master(Diagram([_Ramp()]), 0.1).run(1.0)
    tr.save_npz(tmp_path / "u.npz")  # written by numpy (an in-memory trace)
    back = Trace.load_npz(tmp_path / "u.npz", lazy=True)
    assert isinstance(back["ramp.y"], StoredArray)
    _same(tr, back)


def test_a_background_append_writes_in_order_and_its_failure_is_raised(tmp_path, monkeypatch):
    """append(background=True) writes a copy of the rows (the caller refills its buffer at
    once) in a thread, one write at a time so the CRC runs in order; the file equals the
    one written synchronously, and a write that fails raises at the next call."""
    rows = np.arange(40.0).reshape(20, 2)

    def fill(path, background: bool):
        store = NpzStore.create(path, {"x": ((2,), np.float64)}, 20)
        buf = {"x": np.zeros((3, 2))}
        for start in range(0, 20, 3):
            n = min(3, 20 - start)
            buf["x"][:n] = rows[start:start + n]
            store.append(buf, n, background=background)
            buf["x"][:] = -1.0  # refilled at once: the write in the thread is unaffected
        store.finish({"x": store.stored("x")})
        store.close()

    fill(tmp_path / "a.npz", True)
    fill(tmp_path / "b.npz", False)
    _valid(tmp_path / "a.npz")
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    assert np.array_equal(np.load(tmp_path / "a.npz")["x"], rows)
    store = NpzStore.create(tmp_path / "c.npz", {"x": ((2,), np.float64)}, 20)

    def full(*a):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(trace_stream.os, "pwrite", full)
    store.append({"x": rows[:3]}, 3, background=True)
    with pytest.raises(OSError, match="No space left"):
        store.wait()
    monkeypatch.undo()
    store.wait()  # raised once
    store.close()
