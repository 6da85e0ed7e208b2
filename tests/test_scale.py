"""Large fleets (issue 27): fleet traces stored as fleets with per-agent views and
labels, thinned and float32 recording, sparse topology checks, the batched QP of the
constrained rows against DAQP, and the single-call fast path of LinearMPC.solve."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hycosim.automaton import Diagram, Master, ParameterError, ShapeError, Trace
from hycosim.automaton.native import accelerate
from hycosim.automaton.trace import Jump
from hycosim.components.control.blocks import MPCController
from hycosim.components.control.mpc import OPTIMAL, LinearMPC
from hycosim.components.formation.graph import Topology, line, ring, sensing_topology
from hycosim.components.quadrotor.attitude import attitude_error_model
from hycosim.components.quadrotor.plant import QuadrotorParams, torque_bounds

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


P = QuadrotorParams()
A, B = attitude_error_model(P.inertia, 0.01)
TAU = torque_bounds(P)
DU = np.array([0.3, 0.3, 0.03])
Q = np.diag([1000.0] * 3 + [10.0] * 3)


def _paper_mpc(**kw) -> LinearMPC:
    return LinearMPC(A, B, Np=20, Nc=15, Q=Q, R=np.eye(3), u_min=-TAU, u_max=TAU, du_min=-DU,
                     du_max=DU, dt=0.01, **kw)


def test_a_controller_period_other_than_its_design_dt_is_refused():
    mpc = _paper_mpc()
    with pytest.raises(ParameterError, match=r"`period` of block 'm' must be the sample time "
                                             r"its design was made for, dt = 0.01 s; got 0.02"):
        MPCController("m", mpc, period=0.02)
    from hycosim.automaton.blocks import Constant

    d = Diagram()
    d.add(Constant("x", np.zeros(6)))
    d.add(MPCController("m", mpc))
    d.connect("x.out", "m.x")
    with pytest.raises(ParameterError, match=r"block 'm' would run every 0.02 s, but its design "
                                             r"was made for the sample time dt = 0.01 s"):
        Master(d, 0.02)
    Master(d, 0.01)  # the design's own step is fine


@pytest.mark.parametrize("compiled", [False, True])
def test_batched_qp_rows_equal_daqp_and_their_warm_start(compiled):
    lib = accelerate("qp", "auto", None) if compiled else None  # the batched QP's twin
    if compiled and lib is None:
        pytest.skip("no C compiler")
    mpc = _paper_mpc()
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, (40, 6)) * np.array([0.3] * 3 + [1.5] * 3)
    U0 = rng.uniform(-1, 1, (40, 3)) * TAU * 0.9
    Z = mpc.stack(X, U0)
    plans = np.zeros((40, mpc.Nc * 3))
    active = np.zeros((40, 2 * mpc.Nc * 3), np.int8)
    U, status = mpc.solve_rows(Z, plans, active=active, qp=lib)
    assert (status == OPTIMAL).sum() > 30
    for k in np.flatnonzero(status == OPTIMAL):
        lo = np.r_[mpc._du_lo, mpc._u_lo - np.tile(U0[k], mpc.Nc)]
        hi = np.r_[mpc._du_hi, mpc._u_hi - np.tile(U0[k], mpc.Nc)]
        mpc.backend.reset()
        ref, _, _ = mpc.backend.solve(mpc._F @ Z[k], lo, hi)
        np.testing.assert_allclose(plans[k], ref, rtol=0, atol=1e-8)
        v = mpc._S @ ref  # every bound held active is one the solution sits on
        at = np.minimum(np.abs(v - lo), np.abs(v - hi)) < 1e-7
        assert active[k].any() and np.all(at[active[k] != 0])
    # warm-started from those active sets, the same problems give the same plans
    again = np.zeros_like(plans)
    mpc.solve_rows(Z, again, active=active, qp=lib)
    np.testing.assert_allclose(again, plans, rtol=0, atol=1e-12)


def test_compiled_and_numpy_active_sets_agree():
    lib = accelerate("qp", "auto", None)
    if lib is None:
        pytest.skip("no C compiler")
    mpc = _paper_mpc()
    rng = np.random.default_rng(4)
    Z = mpc.stack(rng.uniform(-1, 1, (30, 6)) * np.array([0.3] * 3 + [1.5] * 3),
                  np.zeros((30, 3)))
    du0 = (np.full((30, 3), -0.01), np.full((30, 3), 0.02))
    out = []
    for L in (lib, None):
        plans, act = np.zeros((30, mpc.Nc * 3)), np.zeros((30, 2 * mpc.Nc * 3), np.int8)
        out.append((mpc.solve_rows(Z, plans, du0, active=act, qp=L), plans, act))
    (a, pa, aa), (b, pb, ab) = out
    np.testing.assert_allclose(pa, pb, rtol=0, atol=1e-12)
    assert np.array_equal(a[1], b[1]) and np.array_equal(aa, ab)
    assert np.all(pa[:, :3] >= -0.01 - 1e-9) and np.all(pa[:, :3] <= 0.02 + 1e-9)


def test_solve_fast_path_equals_the_checked_path_and_still_refuses_bad_input():
    mpc, ref = _paper_mpc(), _paper_mpc()
    x, u = np.array([1e-3, -2e-3, 1e-3, 0.0, 1e-2, 0.0]), np.zeros(3)
    for _ in range(5):
        fast = mpc.solve(x, u)
        slow = ref._solve_checked(x, u, None, None, None)
        np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-15)
        np.testing.assert_allclose(mpc.plan, ref.plan, rtol=0, atol=1e-15)
        assert mpc.stats.status == "unconstrained"
        x, u = A @ x + B @ fast, fast
    with pytest.raises(ParameterError, match=r"`u_prev` must lie inside \[u_min, u_max\]"):
        mpc.solve(x, 2 * TAU)
    with pytest.raises(ShapeError):
        mpc.solve(np.zeros(5), u)
    with pytest.raises(ParameterError, match=r"`x`"):
        mpc.solve(np.full(6, np.nan), u)
    big = mpc.solve(np.array([0.5, 0, 0, 0, 0, 0]), np.zeros(3))  # the QP path
    assert mpc.stats.status == "optimal" and np.all(np.abs(big) <= TAU + 1e-12)


def test_sparse_topology_checks_equal_the_dense_ones():
    n = 12
    dense = Topology.from_adjacency(ring(n).adjacency, (0, 5))
    sparse = ring(n, (0, 5))
    assert "A" not in sparse._cache  # built from its edges: no N x N matrix
    assert sparse.edge_set() == dense.edge_set() and sparse.n_edges() == dense.n_edges() == n
    np.testing.assert_array_equal(sparse.G, dense.G)
    assert sparse.unreached() == dense.unreached() == []
    I, J = sparse.edge_pairs()
    assert list(zip(I.tolist(), J.tolist(), strict=True)) == sorted(
        {(min(i, j), max(i, j)) for i, j in dense.edge_set()})
    A = np.zeros((5, 5))
    A[0, 1] = A[1, 0] = A[2, 3] = A[3, 2] = 1.0
    cut = Topology.from_adjacency(A, (0,))
    assert cut.unreached() == [2, 3, 4] and cut.isolated() == [4]
    with pytest.raises(ParameterError, match=r"no leader reaches agent\(s\) \[2, 3, 4\]"):
        cut.check()
    A[2, 4] = 1.0
    with pytest.raises(ParameterError, match=r"must be symmetric .* got a\[2, 4\] = 1 but "
                                             r"a\[4, 2\] = 0"):
        Topology.from_adjacency(A, (0,))
    directed = line(6, (0,), directed=True)  # information flows 0 -> 1 -> ... -> 5
    assert directed.unreached() == [] and line(6, (5,), directed=True).unreached() == [0, 1, 2,
                                                                                          3, 4]
    pos = np.c_[np.arange(n) * 1.0, np.zeros((n, 2))]
    pos[7:] += 10.0
    near = sensing_topology(sparse, pos, 1.5)
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    assert near.edge_set() == frozenset(
        zip(*np.nonzero(np.where(d <= 1.5, dense.adjacency, 0)), strict=True))


def test_a_ring_of_16384_agents_is_checked_without_a_dense_matrix():
    t = ring(16384, list(range(0, 16384, 16)))
    t.check()
    assert "A" not in t._cache and "G" not in t._cache
    assert t.n_edges() == 16384 and t.degree().max() == 2
