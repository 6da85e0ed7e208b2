"""The engine's library blocks: state space, ODE, sources and sums, mux/demux, selector,
saturation, rate transition, noise and tables."""

from __future__ import annotations

import sys

import control
import numpy as np
import pytest
from hycosim.automaton import (
    BandLimitedWhiteNoise,
    Constant,
    Demux,
    Diagram,
    Mux,
    NonlinearIOBlock,
    ODEBlock,
    ParameterError,
    RateTransition,
    Recorder,
    Saturation,
    Selector,
    ShapeError,
    SimulationError,
    StateSpace,
    Step,
    Sum,
    Table,
    ZeroOrderHold,
    simulate,
)


def test_mux_demux_and_selector_route_components():
    d = Diagram([Constant("a", [1.0, 2.0]), Constant("b", 3.0), Mux("mux", [2, 1]),
                 Demux("dmx", [1, 2]), Selector("sel", 3, [2, 0, 0])])
    d.connect("a.out", "mux.in0")
    d.connect("b.out", "mux.in1")
    d.connect("mux.out", "dmx.in")
    d.connect("mux.out", "sel.in")
    tr = simulate(d, 0.1, 0.2)
    np.testing.assert_array_equal(tr["mux.out"][-1], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(tr["dmx.out0"][-1], [1.0])
    np.testing.assert_array_equal(tr["dmx.out1"][-1], [2.0, 3.0])
    np.testing.assert_array_equal(tr["sel.out"][-1], [3.0, 1.0, 1.0])


@pytest.mark.parametrize("make, exc, match", [
    (lambda: Mux("m", []), ParameterError, r"`sizes` must be a non-empty list"),
    (lambda: Demux("m", [2, 0]), ParameterError, r"`sizes\[1\]` must be a positive int"),
    (lambda: Selector("s", 3, [3]), ParameterError, r"`indices` must be a non-empty list of "
                                                     r"ints in \[0, 2\]; got \[3\]"),
    (lambda: Selector("s", 3, [0.5]), ParameterError, r"`indices` must be"),
    (lambda: Saturation("s", 2, [0, 1, 2], 1), ShapeError, r"`lower` and `upper` must be "
                                                           r"scalars or of size 2"),
    (lambda: Saturation("s", 2, 1.0, 0.0), ParameterError, r"`lower` must be <= `upper`"),
    (lambda: BandLimitedWhiteNoise("n", 1, power=-1.0), ParameterError,
     r"`power` must be a number >= 0"),
    (lambda: BandLimitedWhiteNoise("n", 1, period=0.0), ParameterError, r"`period`"),
])
def test_bad_block_arguments_raise(make, exc, match):
    with pytest.raises(exc, match=match):
        make()


def test_saturation_clips_each_component_to_its_bounds():
    d = Diagram([Table("u", [0.0, 1.0], [[-5.0, -5.0], [5.0, 5.0]]),
                 Saturation("sat", 2, [-1.0, -np.inf], [2.0, 0.5])])
    d.connect("u.out", "sat.in")
    tr = simulate(d, 0.01, 1.0)
    u = tr["u.out"]
    np.testing.assert_array_equal(tr["sat.out"][:, 0], np.clip(u[:, 0], -1.0, 2.0))
    np.testing.assert_array_equal(tr["sat.out"][:, 1], np.minimum(u[:, 1], 0.5))


def test_rate_transition_samples_a_fast_signal_and_holds_it():
    d = Diagram([Table("ramp", [0.0, 1.0], [0.0, 1.0]), RateTransition("rt", 1, 0.05)])
    d.connect("ramp.out", "rt.in")
    tr = simulate(d, 0.01, 0.2)
    held = tr["rt.out"][:, 0]
    k = np.arange(len(tr.t))
    np.testing.assert_allclose(held, tr.t[(k // 5) * 5], atol=1e-12)  # the value at 0.05 j


def _noise(period: float, power: float, seconds: float, seed: int = 3) -> np.ndarray:
    tr = simulate(Diagram([BandLimitedWhiteNoise("n", 2, power=power, period=period,
                                                 seed=seed)]), period, seconds)
    return tr["n.out"]


def test_noise_variance_scales_with_the_sample_time_and_its_low_frequency_power_does_not():
    """Samples have variance power / period; the mean over T seconds has variance
    power / T for any period (the PSD height of the white noise approximated)."""
    power, T = 0.5, 1.0
    for period in (0.01, 0.05):
        x = _noise(period, power, 400.0)[:-1]
        n = x.size // 2  # two independent channels
        assert np.var(x) == pytest.approx(power / period, rel=4 * np.sqrt(2 / x.size))
        per_window = int(round(T / period))
        means = x[: x.shape[0] // per_window * per_window].reshape(-1, per_window, 2).mean(1)
        assert np.var(means) == pytest.approx(power / T, rel=4 * np.sqrt(2 / means.size))
        assert abs(np.corrcoef(x[:-1, 0], x[1:, 0])[0, 1]) < 4 / np.sqrt(n)  # white


def test_noise_is_repeatable_by_seed_and_rolls_back():
    np.testing.assert_array_equal(_noise(0.1, 1.0, 5.0), _noise(0.1, 1.0, 5.0))
    assert not np.array_equal(_noise(0.1, 1.0, 5.0), _noise(0.1, 1.0, 5.0, seed=4))
    b = BandLimitedWhiteNoise("n", 1, power=1.0, period=0.1, seed=1)
    b.initialize(0.0)
    b.do_step(0.0, 0.1)
    saved = b.get_state()
    b.do_step(0.1, 0.1)
    first = b.x.copy()
    b.set_state(saved)
    b.do_step(0.1, 0.1)
    np.testing.assert_array_equal(b.x, first)


def test_python_control_signal_names_become_port_and_trace_labels():
    motor = control.ss([[-2.0]], [[2.0]], [[1.0], [2.0]], [[0.0], [0.0]], inputs=["voltage"],
                       outputs=["omega", "torque"], name="motor")
    cart = control.nlsys(lambda t, x, u, p: [x[1], u[0]], lambda t, x, u, p: x, states=2,
                         inputs=["force"], outputs=["pos", "vel"], name="cart")
    plain = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]])  # default names u[0], y[0]
    d = Diagram([Constant("v", 1.0), StateSpace("motor", motor), NonlinearIOBlock("cart", cart),
                 StateSpace("plain", plain)])
    for dst in ("motor.in", "cart.in", "plain.in"):
        d.connect("v.out", dst)
    blocks = d.blocks
    assert blocks["motor"].port_labels == {"in": ["voltage"], "out": ["omega", "torque"]}
    assert blocks["plain"].port_labels == {}
    tr = simulate(d, 0.01, 0.1)
    assert tr.labels["motor.out"] == ["motor.omega", "motor.torque"]
    assert tr.labels["cart.out"] == ["cart.pos", "cart.vel"]
    assert "plain.out" not in tr.labels
    assert tr["motor.out"][-1, 1] == pytest.approx(2 * (1 - np.exp(-0.2)), rel=1e-9)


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

CSV = """# set-points of a PI loop, written as Modelica's CombiTimeTable reads them
time, w, load
0.0, 0.0, 1.0
1.0, 0.0, 1.0
1.0, 2.0, 1.0
2.0, 2.0, 3.0
2.0, -1.0, 3.0
3.0, -1.0, 3.0
"""


def _at(table: Table, t: float) -> np.ndarray:
    table.output(t)
    return table.y["out"].copy()


def test_a_repeated_time_is_a_step_with_left_and_right_values():
    t = Table("w", [0.0, 1.0, 1.0, 2.0], [0.0, 1.0, 3.0, 5.0])
    assert _at(t, 0.5)[0] == 0.5  # linear before the step
    assert _at(t, 1.0 - 1e-9)[0] == pytest.approx(1.0 - 1e-9, abs=1e-15)  # left value
    assert _at(t, 1.0)[0] == 3.0  # at the step: the right value
    assert _at(t, 0.1 * 10)[0] == 3.0  # a grid time a few ulps off the step
    assert _at(t, 1.5)[0] == 4.0
    h = Table("w", [0.0, 1.0, 1.0, 2.0], [0.0, 1.0, 3.0, 5.0], kind="hold")
    assert [_at(h, x)[0] for x in (0.0, 0.99, 1.0, 1.99, 2.0, 9.0)] == [0, 0, 3, 3, 5, 5]
    assert Table("w", [0.0, 1.0], [1.0, 4.0], kind="zoh").kind == "hold"  # the old name


def test_extrapolation_hold_periodic_and_error():
    times, vals = [1.0, 2.0, 3.0], [[0.0], [10.0], [20.0]]
    hold = Table("w", times, vals)
    assert _at(hold, 0.0)[0] == 0.0 and _at(hold, 7.0)[0] == 20.0
    per = Table("w", times, vals, extrapolation="periodic")
    # period 2 s: t = 4.5 -> 2.5, t = 0.5 -> 2.5, t = 5 -> 1 (the period's boundary)
    assert _at(per, 4.5)[0] == pytest.approx(15.0, abs=1e-12)
    assert _at(per, 0.5)[0] == pytest.approx(15.0, abs=1e-12)
    assert _at(per, 5.0)[0] == 0.0
    err = Table("w", times, vals, extrapolation="error")
    assert _at(err, 3.0)[0] == 20.0
    with pytest.raises(SimulationError, match=r"table 'w' has no value at t = 3\.5 s: its "
                                              r"times span 1 \.\. 3 s and extrapolation is "
                                              r"'error'"):
        err.output(3.5)


def test_table_arguments_are_checked():
    with pytest.raises(ParameterError, match=r"`times`: 1\.0 appears more than twice"):
        Table("w", [0.0, 1.0, 1.0, 1.0], [0, 1, 2, 3])
    with pytest.raises(ParameterError, match=r"`times` must be finite, non-decreasing"):
        Table("w", [0.0, 2.0, 1.0], [0, 1, 2])
    with pytest.raises(ShapeError, match=r"`values` must have shape \(2, n\)"):
        Table("w", [0.0, 1.0], [0, 1, 2])
    with pytest.raises(ParameterError, match=r"`values` must be finite"):
        Table("w", [0.0, 1.0], [0, np.nan])
    with pytest.raises(ParameterError, match=r"`kind` must be 'linear' or 'hold'; got 'cubic'"):
        Table("w", [0.0, 1.0], [0, 1], kind="cubic")
    with pytest.raises(ParameterError, match=r"`extrapolation` must be one of \('hold', "
                                             r"'periodic', 'error'\); got 'linear'"):
        Table("w", [0.0, 1.0], [0, 1], extrapolation="linear")
    with pytest.raises(ParameterError, match=r"'periodic' needs a table that spans a time"):
        Table("w", [1.0], [0], extrapolation="periodic")
    with pytest.raises(ParameterError, match=r"`names` must be 2 distinct non-empty names "
                                             r"other than 'out'"):
        Table("w", [0.0, 1.0], [[0, 1], [2, 3]], names=["a", "a"])


@pytest.mark.parametrize("reader", ["pandas", "csv"])
def test_from_csv_by_header_names(tmp_path, monkeypatch, reader):
    if reader == "csv":
        monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas raises ImportError
    else:
        pytest.importorskip("pandas")
    path = tmp_path / "setpoints.csv"
    path.write_text(CSV)
    t = Table.from_csv("sp", path, ["load", "w"], kind="hold")
    assert t.names == ["load", "w"] and t.outputs == {"out": 2, "load": 1, "w": 1}
    assert t.port_labels == {"out": ["load", "w"]}
    t.output(1.0)
    assert t.y["out"].tolist() == [1.0, 2.0] and t.y["w"].tolist() == [2.0]
    t.output(2.5)
    assert t.y["load"].tolist() == [3.0] and t.y["w"].tolist() == [-1.0]
    every = Table.from_csv("sp", path)  # the first column is the time, the others values
    assert every.names == ["w", "load"] and every.source == str(path)
    semi = tmp_path / "semi.csv"
    semi.write_text("t;u\n0;1\n1;3\n")
    assert _at(Table.from_csv("u", semi), 0.5).tolist() == [2.0]
    with pytest.raises(ParameterError, match=r"`columns`: the table 'setpoints\.csv' has no "
                                             r"column 'W'; its header is \['time', 'w', "
                                             r"'load'\]"):
        Table.from_csv("sp", path, ["W"])
    bad = tmp_path / "bad.csv"
    bad.write_text("time,w\n0,1\n1,x\n")
    with pytest.raises(ParameterError, match=r"row 3 of the table 'bad\.csv' holds a cell that "
                                             r"is not a number"):
        Table.from_csv("sp", bad)
    with pytest.raises(ParameterError, match=r"the table '.*nope\.csv' does not exist"):
        Table.from_csv("sp", tmp_path / "nope.csv")


def test_write_csv_round_trips_exactly(tmp_path):
    t = Table("sp", [0.0, 0.1, 0.1, 1 / 3], [[0.1, 2.0], [0.2, 1 / 7], [0.3, 0.0], [1e-17, 5]],
              names=["a", "b"], kind="hold", extrapolation="periodic")
    t.write_csv(tmp_path / "t.csv")
    r = Table.from_csv("sp", tmp_path / "t.csv", kind="hold", extrapolation="periodic")
    assert np.array_equal(r.times, t.times) and np.array_equal(r.values, t.values)
    assert r.names == ["a", "b"]


def test_a_table_in_a_diagram_steps_on_the_grid():
    d = Diagram([Table("w", [0.0, 0.3, 0.3, 1.0], [1.0, 1.0, 4.0, 4.0], kind="hold",
                       names=["w"])])
    tr = simulate(d, 0.1, 1.0)
    assert np.array_equal(tr["w.w"][:, 0], np.where(tr.t >= 0.3 - 1e-12, 4.0, 1.0))
