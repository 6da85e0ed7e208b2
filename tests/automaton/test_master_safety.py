"""What the master refuses or survives: non-finite outputs, shapes that change, steps off the
grid, traces too large, stop requests, thinned recording, and traces that do not load."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import Block, Diagram, Master, ParameterError, Trace, simulate
from hycosim.automaton.exceptions import SimulationError
from hycosim.automaton.master import MAX_TRACE_BYTES


class _Emit(Block):
    """Outputs ``values(t)`` on a port declared with ``n`` entries."""

    def __init__(self, values, n: int = 2, name: str = "src"):
        super().__init__(name, outputs={"out": n})
        self.values = values

    def output(self, t: float) -> None:
        self.y["out"] = self.values(t)


class _StopAt(Block):
    """Asks its master to stop when its output is computed at ``t_stop``."""

    def __init__(self, t_stop: float):
        super().__init__("stopper", outputs={"out": 1})
        self.t_stop, self.master = t_stop, None

    def output(self, t: float) -> None:
        self.y["out"] = np.array([t])
        if t >= self.t_stop - 1e-12:
            self.master.request_stop()


# -- the master checks what it moves ---------------------------------------------------------
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_output_names_block_port_and_time(bad):
    d = Diagram([_Emit(lambda t: np.array([1.0, bad if t > 0.25 else 0.0]))])
    with pytest.raises(SimulationError, match=r"block 'src' set output 'out' to a non-finite "
                                              r"value at t = 0.3 s \(step 3\)") as err:
        simulate(d, 0.1, 1.0)
    e = err.value
    assert (e.block, e.port, e.t) == ("src", "out", pytest.approx(0.3))
    assert np.allclose(e.trace.t, [0.0, 0.1, 0.2])  # the partial trace, up to the failure


def test_non_finite_entry_of_an_array_port_is_located():
    """A fleet port (N, k): the error says which row (instance) and column."""
    class Fleet(Block):
        def __init__(self):
            super().__init__("fleet", outputs={"x": (3, 2)})

        def output(self, t):
            x = np.zeros((3, 2))
            x[2, 1] = np.nan if t > 0.15 else 0.0
            self.y["x"] = x

    with pytest.raises(SimulationError, match=r"block 'fleet' set output 'x' to a non-finite "
                                              r"value at index \(2, 1\) at t = 0.2 s") as err:
        simulate(Diagram([Fleet()]), 0.1, 1.0)
    assert err.value.index == (2, 1) and err.value.port == "x"


def test_output_whose_shape_changes_after_t0_is_an_error():
    d = Diagram([_Emit(lambda t: np.zeros(2 if t < 0.15 else 3))])
    with pytest.raises(SimulationError, match=r"block 'src' set output 'out' with shape \(3,\); "
                                              r"its port declares \(2,\) \(t = 0.2 s, step 2\)"):
        simulate(d, 0.1, 1.0)


def test_huge_finite_values_pass_the_check():
    """0 * 1e308 is 0: the check must not mistake a large finite value for an overflow."""
    tr = simulate(Diagram([_Emit(lambda t: np.array([1e308, -1e308]))]), 0.1, 0.3)
    assert np.all(tr["src.out"] == [1e308, -1e308])


def test_output_check_can_be_switched_off_for_the_benchmark_baseline():
    d = Diagram([_Emit(lambda t: np.array([np.nan, 0.0]))])
    tr = Master(d, 0.1, check_outputs=False).run(0.2)
    assert np.isnan(tr["src.out"][:, 0]).all()


def test_t_stop_off_the_step_grid_is_an_error():
    d = Diagram([_Emit(lambda t: np.zeros(2))])
    with pytest.raises(ParameterError, match=r"`t_stop` must be on the step grid t0 \+ k\*0.1; "
                                             r"got 1.05 \(the nearest grid times are 1 and 1.1\)"):
        Master(d, 0.1).run(1.05)
    assert Master(d, 0.1).run(1.1).t[-1] == pytest.approx(1.1)  # on the grid up to round-off


def test_a_trace_too_large_is_refused_before_allocating():
    d = Diagram([_Emit(lambda t: np.zeros(2))])
    with pytest.raises(ParameterError, match=r"`t_stop` = 1e\+12 means 1e\+13 samples of 2 "
                                             r"recorded values, a trace of .* GiB; the limit"):
        Master(d, 0.1).run(1e12)
    assert MAX_TRACE_BYTES == 2 * 2**30


def test_request_stop_ends_the_run_at_a_step_boundary():
    blk = _StopAt(0.5)
    m = Master(Diagram([blk]), 0.1)
    blk.master = m
    tr = m.run(10.0)
    assert np.allclose(tr.t, np.arange(6) * 0.1) and tr.meta["stopped"]
    assert tr.meta["t_stop"] == pytest.approx(0.5)
    assert np.allclose(tr["stopper.out"][:, 0], tr.t)
    blk.t_stop = np.inf  # the flag was cleared: the next run goes to the end
    tr = m.run(1.0)
    assert len(tr) == 11 and not tr.meta["stopped"]


def test_request_stop_before_run_keeps_only_t0():
    m = Master(Diagram([_Emit(lambda t: np.zeros(2))]), 0.1)
    m.request_stop()
    tr = m.run(5.0)
    assert len(tr) == 1 and tr.meta["stopped"] and tr.t[0] == 0.0


# -- traces that cannot be read ------------------------------------------------------------
def _small_trace() -> Trace:
    return simulate(Diagram([_Emit(lambda t: np.array([t, 2 * t]))]), 0.1, 0.5)


def test_loading_a_trace_of_the_wrong_format_is_one_error(tmp_path):
    tr = _small_trace()
    npz, csv = tr.save_npz(tmp_path / "t.npz"), tr.save_csv(tmp_path / "t.csv")
    with pytest.raises(ParameterError, match=r"`path` .*t.csv' is not a readable hycosim .npz "
                                             r"trace: ValueError"):
        Trace.load_npz(csv)
    with pytest.raises(ParameterError, match=r"is not a readable hycosim CSV trace"):
        Trace.load_csv(npz)
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(ParameterError, match=r"empty.csv' is not a readable hycosim CSV trace: "
                                             r"StopIteration"):
        Trace.load_csv(tmp_path / "empty.csv")
    with pytest.raises(ParameterError, match=r"FileNotFoundError"):
        Trace.load_npz(tmp_path / "missing.npz")


def test_a_truncated_npz_is_an_error_not_a_shorter_trace(tmp_path):
    path = _small_trace().save_npz(tmp_path / "t.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ParameterError, match=r"is not a readable hycosim .npz trace: BadZipFile"):
        Trace.load_npz(path)


def _ramp_diagram():
    from hycosim.automaton.blocks import Table

    return Diagram([Table("ramp", [0.0, 1.0], [[0.0, 1.0], [1.0, 3.0]])])


def test_thinned_and_float32_recording():
    d = _ramp_diagram()
    full = Master(d, 0.01).run(0.47)
    thin = Master(d, 0.01, record_every=10, record_dtype="float32").run(0.47)
    assert np.allclose(thin.t, [0.0, 0.1, 0.2, 0.3, 0.4, 0.47])  # and the last step
    sig = next(iter(full.signals))
    assert thin[sig].dtype == np.float32
    np.testing.assert_allclose(thin[sig], full[sig][[0, 10, 20, 30, 40, 47]], rtol=1e-6)
    assert thin.meta["record_every"] == 10 and thin.meta["record_dtype"] == "float32"
    assert "record_every" not in full.meta
    with pytest.raises(ParameterError, match=r"`record_every` must be a positive int"):
        Master(d, 0.01, record_every=0)
    with pytest.raises(ParameterError, match=r"`record_dtype` must be 'float64' or 'float32'; "
                                             r"got 'int8'"):
        Master(d, 0.01, record_dtype="int8")
