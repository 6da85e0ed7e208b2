"""The run's metrics and control report over chunks of samples: a streamed trace (read
from its file) gives the in-memory trace's numbers exactly, chunked sums agree with
numpy's sums over the whole run, and the first losses are where they were put."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import Master, Trace
from hycosim.automaton.trace_stream import StoredArray, is_stored
from hycosim.studies import metrics
from hycosim.studies.builder import build
from hycosim.studies.scenario import load_scenario
from hycosim.studies.simulation import agent_trace


@pytest.fixture(scope="module")
def ring(tmp_path_factory):
    """An 8-agent ring over 1.5 s (151 samples), with losses put into its state: agent 3
    non-finite from sample 40, agent 5's yaw rate past its limit at samples 77.., agent 6
    rolled past 20 deg at sample 150 (the last); and the same trace read from a file."""
    n = 8
    over = {"duration": 1.5, "formation.agents": n, "formation.topology": "ring",
            "formation.leaders": [0],
            "formation.offsets": [[1.5 * (i // 3), 1.5 * (i % 3), 0.0] for i in range(n)],
            "disturbance.noise_start": 0.5}
    sc = load_scenario("paper-noise", over)
    d, info = build(sc, layout="fleet")
    tr = Master(d, sc.dt, record=info.record, progress=False).run(sc.duration)
    agent_trace(tr, "fleet", n, slice(0, n), False)
    X = np.array(tr.signals["state"])
    X[40:, 3, 4] = np.nan
    X[77:, 5, 11] = 3.0
    X[150, 6, 6] = 0.5
    tr.signals["state"] = X
    path = tr.save_npz(tmp_path_factory.mktemp("metrics") / "trace.npz")
    ts = Trace.load_npz(path, lazy=True)
    assert is_stored(ts) and isinstance(ts.signals["state"], StoredArray)
    return sc, info, tr, ts


def _floats(d: dict) -> dict:
    return {k: np.array(v, dtype=float) for k, v in d.items()
            if v is not None and not isinstance(v, (str, bool))}


@pytest.mark.parametrize("keep", [True, False])
@pytest.mark.parametrize("numbers", [metrics.CHUNK_NUMBERS, 3 * 8 * 7, 1])
def test_streamed_trace_gives_the_in_memory_numbers_exactly(ring, monkeypatch, numbers, keep):
    # chunks of all 151 samples, of 7 samples (21 pieces, the last of 4), of one sample;
    # the pair distances kept between the two passes or computed again
    sc, info, tr, ts = ring
    monkeypatch.setattr(metrics, "CHUNK_NUMBERS", numbers)
    monkeypatch.setattr(metrics, "KEEP_NUMBERS", metrics.KEEP_NUMBERS if keep else 0)
    with np.errstate(all="ignore"):
        assert metrics.formation_metrics(sc, ts, info) == metrics.formation_metrics(sc, tr,
                                                                                    info)
        assert metrics.control_report(ts, info) == metrics.control_report(tr, info)


@pytest.mark.parametrize("keep", [True, False])
def test_chunked_metrics_equal_the_sums_over_the_whole_run(ring, monkeypatch, keep):
    # an independent computation: numpy over the whole (K, N, k) arrays, to 1e-12
    sc, info, tr, _ = ring
    monkeypatch.setattr(metrics, "CHUNK_NUMBERS", 3 * 8 * 7)
    monkeypatch.setattr(metrics, "KEEP_NUMBERS", metrics.KEEP_NUMBERS if keep else 0)
    with np.errstate(all="ignore"):
        got = _floats(metrics.formation_metrics(sc, tr, info))
    X, A = tr["state"], tr["attitude_ref"]
    tau, r, off = tr["torque_cmd"], tr["reference"][:, :3], np.asarray(info.offsets)
    K = len(tr.t)
    late = tr.t >= metrics.disturbance_onset(sc) - 1e-9
    assert 0 < late.sum() < K
    e2 = np.sum((X[..., :3] - r[:, None] - off) ** 2, axis=-1)
    a2 = np.sum((X[..., 6:9] - A) ** 2, axis=-1)
    dtau = np.diff(tau, axis=0) / sc.dt
    I, J = (np.asarray(v) for v in info.topology.edge_pairs())
    D = X[:, I, :3] - X[:, J, :3]
    dist = np.linalg.norm(D, axis=-1)
    want = {"rms_position_error_m": np.sqrt(e2.mean(0)),
            "rms_attitude_error_rad": np.sqrt(a2.mean(0)),
            "rms_position_error_after_onset_m": np.sqrt(e2[late].mean(0)),
            "rms_attitude_error_after_onset_rad": np.sqrt(a2[late].mean(0)),
            "max_abs_torque_Nm": np.abs(tau).max(0),
            "max_abs_dtorque_Nm": np.abs(dtau * sc.dt).max(0),
            "rms_torque_Nm": np.sqrt(np.sum(tau ** 2, axis=-1).mean(0)),
            "rms_torque_rate_Nm_per_s": np.sqrt(np.sum(dtau ** 2, axis=-1).mean(0)),
            "formation_rms_error_m": np.sqrt(np.sum((D - (off[I] - off[J])) ** 2)
                                             / (K * len(I))),
            "inter_agent_distance_cv": np.max(dist.std(0) / dist.mean(0))}
    for key, w in want.items():
        g = got[key]
        assert np.isfinite(w).all(), key  # (agent 3's non-finite velocity is in none)
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=0, err_msg=key)


@pytest.mark.parametrize("numbers", [3 * 8 * 7, 3 * 8 * 40])
def test_first_losses_are_found_across_chunks(ring, monkeypatch, numbers):
    sc, info, tr, ts = ring
    monkeypatch.setattr(metrics, "CHUNK_NUMBERS", numbers)
    t = tr.t
    rep = {c["agent"]: c for c in metrics.control_report(ts, info)}
    assert rep[3]["vehicle"]["reason"] == "non-finite state"
    assert rep[3]["lost_at_s"] == pytest.approx(t[40], abs=0)
    assert rep[5]["vehicle"]["reason"].startswith("yaw rate 3 > ")
    assert rep[5]["lost_at_s"] == t[77]
    roll = abs(0.5 - tr["attitude_ref"][150, 6, 0])
    assert rep[6]["vehicle"]["reason"].startswith(f"attitude error (roll) {roll:.5g} > ")
    assert rep[6]["lost_at_s"] == t[150]
    assert [i for i, c in rep.items() if not c["kept"]] == [3, 5, 6]
