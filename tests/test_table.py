"""Tables as users write them (issue 33): steps as repeated times, linear or hold
interpolation, hold / periodic / error extrapolation, columns by header name, CSV read
with pandas or the standard library's csv."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from hycosim.automaton import Diagram, ParameterError, ShapeError, SimulationError, Table, simulate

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
