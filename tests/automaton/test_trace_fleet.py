"""Fleet signals in a trace: one array with per-agent views and labels, every format, pandas
and xarray, plots, and the summary of a thinned recording."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hycosim.automaton import ParameterError, Trace
from hycosim.automaton.trace import Jump

K, N = 6, 3
NAMES = ["x", "y", "phi", "p"]


def _fleet_trace() -> Trace:
    """A fleet trace of N agents (signals (K, N, k)) with a family's modes and jumps."""
    rng = np.random.default_rng(0)
    tr = Trace(np.linspace(0.0, 0.5, K), {"reference": rng.normal(size=(K, 2)),
                                          "state": rng.normal(size=(K, N, 4)),
                                          "mode": rng.integers(0, 2, (K, N)).astype(float)})
    tr.modes["ctrl"] = rng.integers(0, 2, (K, N))
    tr.jump_counts["ctrl"] = np.cumsum(rng.integers(0, 2, (K, N)), axis=0)
    tr.mode_names["ctrl"] = ["MPC", "TUBE"]
    tr.jumps = [Jump("ctrl", 0.1, 1, "e", "MPC", "TUBE", 0.5, 2)]
    tr.set_labels("reference", ["ref.x", "ref.y"], "m")
    tr.set_fleet("state", "agent{i}", NAMES, ["m", "m", "rad", "rad/s"])
    tr.set_fleet("mode", "agent{i}", ["mode"])
    return tr


def _per_agent(tr: Trace) -> Trace:
    """The same trace with one signal per agent, as traces were stored before."""
    old = Trace(tr.t, {"reference": tr["reference"]})
    spec = {"reference": (tr.labels["reference"], tr.units["reference"])}
    for sig in ("state", "mode"):
        for i in range(N):
            old.signals[f"agent{i}.{sig}"] = tr[f"agent{i}.{sig}"]
            spec[f"agent{i}.{sig}"] = ([f"agent{i}.{c}" for c in tr.instance_columns(sig)],
                                       tr.units.get(sig))
    old.set_labels_many(spec)
    old.modes, old.jump_counts, old.mode_names = tr.modes, tr.jump_counts, tr.mode_names
    old.jumps = tr.jumps
    return old


def _same_agents(a: Trace, b: Trace) -> None:
    """Every per-agent view, column name and unit of ``a`` equal in ``b``."""
    assert np.array_equal(a.t, b.t)
    for sig in a.signals:
        assert a.columns(sig) == b.columns(sig) and a.unit_list(sig) == b.unit_list(sig)
        assert np.array_equal(a[sig], b[sig]), sig
    for i in range(N):
        for sig in ("state", "mode"):
            assert np.array_equal(a[f"agent{i}.{sig}"], b[f"agent{i}.{sig}"])
    for n in a.modes:
        assert np.array_equal(a.modes[n], b.modes[n])
        assert np.array_equal(a.jump_counts[n], b.jump_counts[n])
    assert a.jumps == b.jumps and a.fleets == b.fleets


def test_a_fleet_signal_is_one_array_with_per_agent_views_and_labels():
    tr = _fleet_trace()
    v = tr["agent1.state"]
    assert v.shape == (K, 4) and np.shares_memory(v, tr.signals["state"])
    assert np.array_equal(v, tr.signals["state"][:, 1])
    assert tr["agent2.mode"].shape == (K,)
    assert "agent2.state" in tr and "agent3.state" not in tr and "agent01.state" not in tr
    with pytest.raises(KeyError, match=r"no signal 'agent3.state'"):
        tr["agent3.state"]
    assert tr.keys() == ["reference", "state", "mode"]
    assert tr.columns("state")[:5] == ["agent0.x", "agent0.y", "agent0.phi", "agent0.p",
                                       "agent1.x"]
    assert tr.unit_list("state")[4:8] == ["m", "m", "rad", "rad/s"]
    one = tr.agent(2)
    assert np.array_equal(one["state"], tr["agent2.state"])
    assert np.array_equal(one.modes["ctrl"], tr.modes["ctrl"][:, 2])
    assert one.jumps == tr.jumps and tr.agent(0).jumps == []
    assert one.labels["state"] == NAMES and one.meta["instance"] == 2
    text = repr(tr)
    assert text.startswith("<Trace: 6 samples, t = 0 .. 0.5 s; signals reference (2,), "
                           "state (3, 4) x agent{i}") and "\n" not in text
    with pytest.raises(ParameterError, match=r"`i` must be an instance index in \[0, 2\]; "
                                             r"got 3"):
        tr.agent(3)


def test_set_fleet_checks_its_signal_pattern_and_labels_and_changes_nothing_on_an_error():
    tr = _fleet_trace()
    tr.signals["speed"] = np.zeros(K)
    with pytest.raises(ParameterError, match=r"`name` must be a recorded signal of shape "
                                             r"\(K, N, ...\) to be a fleet; got 'speed' "
                                             r"of shape \(6,\)"):
        tr.set_fleet("speed")
    with pytest.raises(ParameterError, match=r"got 'nothing'\."):
        tr.set_fleet("nothing")
    with pytest.raises(ParameterError, match=r"`pattern` must hold '\{i\}' once"):
        tr.set_fleet("state", "agent")
    with pytest.raises(ParameterError, match=r"`labels` for signal 'state' must be 4 distinct"):
        tr.set_fleet("state", "uav{i}", ["a", "b"])
    assert tr.fleets["state"] == "agent{i}" and tr.labels["state"] == NAMES
    tr.signals["other"] = np.zeros((K, N, 1))
    with pytest.raises(ParameterError, match=r"\['x'\] already name components of other"):
        tr.set_fleet("other", "agent{i}", ["x"])
    tr.set_fleet("other", "uav{i}", ["x"])  # another pattern: other columns, no clash
    assert tr.columns("other") == ["uav0.x", "uav1.x", "uav2.x"]


@pytest.mark.parametrize("fmt", ["npz", "csv", "mat", "parquet"])
def test_every_format_loads_with_the_same_per_agent_names_and_values(tmp_path, fmt):
    tr = _fleet_trace()
    path = tr.save(tmp_path / "t", fmt)
    if fmt == "npz":
        import zipfile

        with zipfile.ZipFile(path) as z:  # one array per signal, not per agent
            assert sorted(i.filename for i in z.infolist()) == sorted(
                ["t.npy", "reference.npy", "state.npy", "mode.npy", "ctrl.mode.npy",
                 "ctrl.j.npy", "__trace__.npy"])
        _same_agents(tr, Trace.load_npz(path))
    elif fmt == "csv":
        # the CSV is column for column the per-agent trace's
        _per_agent(tr).save_csv(tmp_path / "old.csv")
        assert path.read_text() == (tmp_path / "old.csv").read_text()
        _same_agents(tr, Trace.load_csv(path))
    elif fmt == "mat":
        from scipy.io import loadmat

        m = loadmat(path)
        assert m["state"].shape == (K, N, 4) and "agent0_state" not in m
        info = m["hycosim_info"]["state"][0, 0]
        assert [c[0] for c in info["instances"][0, 0].ravel()] == ["agent0", "agent1", "agent2"]
        assert [c[0] for c in info["labels"][0, 0].ravel()] == NAMES
        assert np.array_equal(m["state"][:, 1, 2], tr["agent1.state"][:, 2])
    else:
        pd = pytest.importorskip("pandas")
        pytest.importorskip("pyarrow")
        df = pd.read_parquet(path)
        assert df.index.names == ["time", "instance"] and len(df) == K * N
        assert list(df.columns[:5]) == ["agent", "ref.x", "ref.y", "x", "y"]
        row = df.loc[(tr.t[3], 2)]
        assert row["agent"] == "agent2" and row["phi"] == tr["agent2.state"][3, 2]
        assert row["ref.y"] == tr["reference"][3, 1] and row["ctrl.mode"] == tr.modes["ctrl"][3, 2]
        _same_agents(tr, Trace.from_pandas(df))


def test_wide_pandas_and_xarray_of_a_fleet():
    pd = pytest.importorskip("pandas")
    tr = _fleet_trace()
    df = tr.to_pandas()
    assert list(df.columns[2:6]) == ["agent0.x", "agent0.y", "agent0.phi", "agent0.p"]
    assert np.array_equal(df["agent1.phi"].to_numpy(), tr["agent1.state"][:, 2])
    _same_agents(tr, Trace.from_pandas(df))
    assert isinstance(df, pd.DataFrame)
    with pytest.raises(ParameterError, match=r"`layout` must be 'wide' or 'long'; got 'tall'"):
        tr.to_pandas("tall")
    pytest.importorskip("xarray")
    ds = tr.to_xarray()
    assert ds["state"].dims == ("time", "state.instance", "state.component")
    assert list(ds["state"].coords["state.instance"].values) == ["agent0", "agent1", "agent2"]
    assert float(ds["state"].sel({"state.instance": "agent1", "state.component": "phi"})[3]) \
        == tr["agent1.state"][3, 2]


def test_plot_draws_a_panel_per_signal():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = _fleet_trace()
    fig = tr.plot("reference", "state", agents=(0, 2))
    try:
        axs = fig.axes
        assert len(axs) == 2
        assert [ln.get_label() for ln in axs[1].lines][:2] == ["agent0.x", "agent0.y"]
        assert len(axs[1].lines) == 8 and axs[1].get_ylabel().startswith("state [")
    finally:
        plt.close(fig)


def test_cli_states_a_thinned_recording_in_the_summary(tmp_path, capsys):
    from hycosim.studies.cli import main

    out = tmp_path / "r"
    assert main(["run", "paper-noise", "--duration", "1", "--record-every", "10", "--float32",
                 "--no-figures", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["recording"] == {"every": 10, "dtype": "float32", "samples": 11, "streamed": False,
                              "chunk_samples": None}
    assert s["steps"] == 100 and s["metrics"]["max_abs_dtorque_Nm"] is None
    tr = Trace.load_npz(out / "trace.npz")
    assert tr["agent3.state"].dtype == np.float32 and len(tr) == 11
