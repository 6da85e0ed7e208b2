"""Traces in the users' formats: named, unit-labelled CSV, MATLAB, pandas,
xarray, Parquet, and ``hycosim run --format``."""

from __future__ import annotations

import importlib.util
import re
import sys
import zipfile

import numpy as np
import pytest
from hycosim.automaton import Diagram, HycosimError, ParameterError, Trace, simulate
from hycosim.automaton.trace import matlab_name

MATLAB_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,62}$")


def _ball_trace():
    from hycosim.studies.examples.bouncing_ball import build

    tr = simulate(Diagram([build("located")]), 0.01, 1.5)
    tr.set_labels("ball.x", ["h", "v"], ["m", "m/s"])
    return tr


def _same(a: Trace, b: Trace) -> None:
    assert np.array_equal(a.t, b.t)
    assert a.signals.keys() == b.signals.keys()
    for n in a.signals:
        assert np.array_equal(a[n].reshape(len(a), -1), b[n].reshape(len(b), -1)), n
    for n in a.modes:
        assert np.array_equal(a.modes[n], b.modes[n])
        assert np.array_equal(a.jump_counts[n], b.jump_counts[n])
    assert a.jumps == b.jumps
    assert a.labels == b.labels and a.units == b.units and a.mode_names == b.mode_names


def test_hycosim_run_writes_mat_and_csv_that_matlab_and_pandas_read(tmp_path, capsys):
    pd = pytest.importorskip("pandas")
    from hycosim.studies.cli import main
    from scipy.io import loadmat

    out = tmp_path / "run"
    assert main(["run", "paper-noise", "--duration", "1", "--format", "mat,csv",
                 "--out", str(out), "--no-figures"]) == 0
    assert not (out / "trace.npz").exists()
    m = loadmat(out / "trace.mat")
    names = [k for k in m if not k.startswith("__")]
    assert all(MATLAB_NAME.match(k) for k in names), names
    # a fleet signal is one K x N x k array; the agents' names are labels, not variables
    assert {"time", "state", "torque_cmd", "reference", "ctrl_mode", "hycosim_info"} \
        <= set(names)
    assert not any(k.startswith("agent") for k in names)
    assert m["state"].shape == (101, 4, 12)
    info = m["hycosim_info"]["state"][0, 0]
    assert info["name"][0, 0][0] == "state"
    assert [c[0] for c in info["labels"][0, 0].ravel()][6] == "phi"
    assert [c[0] for c in info["units"][0, 0].ravel()][6] == "rad"
    assert [c[0] for c in info["instances"][0, 0].ravel()] == [f"agent{i}" for i in range(4)]

    df = pd.read_csv(out / "trace.csv")
    assert df.columns[0] == "time"
    assert {"agent0.phi [rad]", "agent2.dpsi [rad/s]", "agent1.T3 [N]", "ref.x [m]",
            "agent0.tau1_cmd [N m]", "ctrl.mode[0]", "ctrl.mode[3]"} <= set(df.columns)
    # the CSV keeps one column per agent and component, agent by agent
    cols = [c for c in df.columns if c.startswith("agent") and c.endswith("[m]")]
    assert cols[:4] == ["agent0.x [m]", "agent0.y [m]", "agent0.z [m]", "agent1.x [m]"]
    assert np.array_equal(df["time"].to_numpy(), m["time"][:, 0])
    assert np.array_equal(df["agent2.phi [rad]"].to_numpy(), m["state"][:, 2, 6])
    back = Trace.load_csv(out / "trace.csv")
    assert np.array_equal(back["agent0.state"], m["state"][:, 0])
    assert back.columns("state")[6] == "agent0.phi"
    assert back.mode_names["ctrl"] == ["MPC", "TUBE"]
    assert back.modes["ctrl"].shape == (101, 4)  # the fleet's switch: a mode per agent
    assert m["ctrl_mode"].shape == (101, 4)


def test_csv_round_trips_and_the_old_format_still_loads(tmp_path):
    tr = _ball_trace()
    tr.save_csv(tmp_path / "b.csv")
    _same(tr, Trace.load_csv(tmp_path / "b.csv"))
    header = (tmp_path / "b.csv").read_text().splitlines()[0]
    assert header == "time,h [m],v [m/s],ball.mode,ball.j"
    old = tmp_path / "old.csv"
    old.write_text("t,ball.x[0],ball.x[1],ball.mode,ball.j\n0.0,1.0,0.0,0,0\n0.1,0.95,-1.0,0,1\n")
    o = Trace.load_csv(old)
    assert np.array_equal(o["ball.x"], [[1.0, 0.0], [0.95, -1.0]])
    assert np.array_equal(o.jump_counts["ball"], [0, 1])


def test_csv_without_or_with_a_mismatched_layout_is_refused(tmp_path):
    tr = _ball_trace()
    tr.save_csv(tmp_path / "b.csv")
    lay = tmp_path / "b.signals.json"
    text = lay.read_text()
    lay.write_text(text.replace('"h [m]"', '"height [m]"'))
    with pytest.raises(ParameterError, match=r"the header does not match 'b.signals.json'"):
        Trace.load_csv(tmp_path / "b.csv")
    lay.unlink()
    with pytest.raises(ParameterError, match=r"its layout file 'b.signals.json' is missing"):
        Trace.load_csv(tmp_path / "b.csv")


def test_npz_keeps_labels_and_units(tmp_path):
    tr = _ball_trace()
    _same(tr, Trace.load_npz(tr.save_npz(tmp_path / "b.npz")))


def test_npz_is_written_uncompressed_and_compressed_files_still_load(tmp_path):
    tr = _ball_trace()
    plain = tr.save_npz(tmp_path / "b.npz")
    old = tr.save_npz(tmp_path / "old.npz", compress=True)  # as traces were written before
    for path, kind in ((plain, zipfile.ZIP_STORED), (old, zipfile.ZIP_DEFLATED)):
        with zipfile.ZipFile(path) as z:
            assert {i.compress_type for i in z.infolist()} == {kind}, path.name
        _same(tr, Trace.load_npz(path))
    assert old.stat().st_size < plain.stat().st_size


def test_to_pandas_round_trips_and_survives_parquet(tmp_path):
    pytest.importorskip("pandas")
    tr = _ball_trace()
    df = tr.to_pandas()
    assert df.index.name == "time" and list(df.columns) == ["h", "v", "ball.mode", "ball.j"]
    assert np.array_equal(df["v"].to_numpy(), tr["ball.x"][:, 1])
    _same(tr, Trace.from_pandas(df))
    pytest.importorskip("pyarrow")
    import pandas as pd

    p = tr.save(tmp_path / "b", "parquet")
    assert p.name == "b.parquet"
    _same(tr, Trace.from_pandas(pd.read_parquet(p)))
    with pytest.raises(ParameterError, match=r"`df` has no attrs\['hycosim'\] layout"):
        Trace.from_pandas(pd.DataFrame({"a": [1.0]}))


def test_trace_load_reads_what_save_wrote_by_its_suffix(tmp_path):
    tr = _ball_trace()
    for fmt in ("npz", "csv"):
        _same(tr, Trace.load(tr.save(tmp_path / f"b-{fmt}", fmt)))
    if all(importlib.util.find_spec(m) for m in ("pandas", "pyarrow")):
        _same(tr, Trace.load(tr.save(tmp_path / "b-pq", "parquet")))
    mat = tr.save(tmp_path / "b", "mat")  # for MATLAB: not read back
    with pytest.raises(ParameterError, match=r"`path` must end in .npz, .csv or .parquet; got "
                                             r"'.*b\.mat'"):
        Trace.load(mat)


def test_to_xarray_has_time_named_components_and_units():
    pytest.importorskip("xarray")
    tr = _ball_trace()
    ds = tr.to_xarray()
    da = ds["ball.x"]
    assert da.dims == ("time", "ball.x.component")
    assert list(da["ball.x.component"].values) == ["h", "v"]
    assert da.attrs["units"] == ["m", "m/s"] and ds["time"].attrs["units"] == "s"
    assert np.array_equal(da.sel({"ball.x.component": "v"}).values, tr["ball.x"][:, 1])
    assert np.array_equal(ds["ball.j"].values, tr.jump_counts["ball"])


def test_missing_optional_dependency_says_how_to_install(monkeypatch):
    tr = _ball_trace()
    monkeypatch.setitem(sys.modules, "xarray", None)
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(HycosimError, match=r"needs xarray.*pip install 'hycosim\[xarray\]'"):
        tr.to_xarray()
    with pytest.raises(HycosimError, match=r"needs pandas.*pip install 'hycosim\[pandas\]'"):
        tr.to_pandas()


def test_matlab_names_and_collisions(tmp_path):
    assert matlab_name("agent0.state") == "agent0_state"
    assert matlab_name("3d.pos[0]") == "x3d_pos_0_"
    assert len(matlab_name("a" * 80)) == 63
    tr = Trace(np.arange(3.0), {"a.b": np.zeros((3, 1)), "a_b": np.ones((3, 1))})
    with pytest.raises(ParameterError, match=r"'a_b' and 'a.b' both map to the MATLAB name 'a_b'"):
        tr.save_mat(tmp_path / "x.mat")


def test_labels_and_units_are_checked():
    tr = _ball_trace()
    tr.signals["other"] = np.zeros((len(tr), 2))
    with pytest.raises(ParameterError, match=r"`labels` for signal 'other' must be 2 distinct"):
        tr.set_labels("other", ["a"])
    with pytest.raises(ParameterError, match=r"\['h'\] already name components of other"):
        tr.set_labels("other", ["h", "w"])
    with pytest.raises(ParameterError, match=r"free of '\[', '\]' and ','; got \['a\[0\]'\]"):
        tr.set_labels("other", ["a[0]", "b"])
    with pytest.raises(ParameterError, match=r"`units` for signal 'other' must be one str or 2"):
        tr.set_labels("other", units=["m", "m", "m"])
    tr.set_labels("other", units="kg")
    assert tr.unit_list("other") == ["kg", "kg"] and tr.columns("other") == ["other[0]",
                                                                            "other[1]"]
    with pytest.raises(ParameterError, match=r"`fmt` must be one of npz, csv, mat, parquet; "
                                             r"got 'hdf5'"):
        tr.save("x", "hdf5")


def test_many_signals_labelled_at_once_as_one_by_one_and_nothing_changes_on_an_error():
    def trace():
        sig = {f"s{i}": np.zeros((3, 2)) for i in range(4)}
        return Trace(np.arange(3.0), sig, labels={"s3": ["a", "b"]})

    # s0 takes s3's old names after s3 gave them up; s1 renames itself: order matters
    spec = {"s3": (["c", "d"], "m"), "s0": (["a", "b"], None), "s1": (None, ["s", "kg"]),
            "s2": (["e", "f"], ["m", "m/s"])}
    one, many = trace(), trace()
    for name, (labels, units) in spec.items():
        one.set_labels(name, labels, units)
    many.set_labels_many(spec)
    assert many.labels == one.labels == {"s3": ["c", "d"], "s0": ["a", "b"], "s2": ["e", "f"]}
    assert many.units == one.units
    for bad, match in (({"s0": (["x", "y"], None), "s1": (["y", "z"], None)},
                        r"`labels` for signal 's1': \['y'\] already name components"),
                       ({"s0": (["a", "b"], None)}, r"\['a', 'b'\] already name components"),
                       ({"s0": (["x", "y"], "m"), "s1": (None, ["m"])},
                        r"`units` for signal 's1' must be one str or 2")):
        tr = trace()
        with pytest.raises(ParameterError, match=match):
            tr.set_labels_many(bad)
        assert tr.labels == {"s3": ["a", "b"]} and tr.units == {}  # the first entry undone


def test_run_rejects_an_unknown_format(capsys):
    from hycosim.studies.cli import main

    assert main(["run", "paper-noise", "--format", "csv,xlsx"]) == 2
    assert capsys.readouterr().err.splitlines()[0] == (
        "hycosim run: error: `--format` must be a comma-separated list of npz, csv, mat, "
        "parquet; got 'csv,xlsx'.")
