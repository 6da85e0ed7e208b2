"""Bad scenario values and files, the output folder's writers, the control-lost metrics,
warnings and failed runs."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from hycosim.automaton import Trace
from hycosim.automaton.exceptions import HycosimError, ParameterError
from hycosim.studies.builder import RunInfo
from hycosim.studies.metrics import (
    ATTITUDE_ERROR_LIMIT_RAD,
    POSITION_ERROR_LIMIT_M,
    control_report,
    yaw_rate_limit,
)
from hycosim.studies.output import OutputDir, strict_json
from hycosim.studies.scenario import load_scenario
from hycosim.studies.simulation import simulate_scenario

# -- scenario values -------------------------------------------------------------------------
BAD_SCENARIOS = [
    ("dt = nan", r"`dt` must be a finite number; got nan"),
    ("duration = inf", r"`duration` must be a finite number; got inf"),
    ("[formation]\nk1 = -inf", r"`formation.k1` must be a finite number; got -inf"),
    ("[disturbance]\nnoise_sigma = [0.1, nan, 0.0]",
     r"`disturbance.noise_sigma\[1\]` must be a finite number"),
    (("[formation]\noffsets = [[0.0, 0.0, inf], [-1.0, 1.0, 0.0], [-2.0, 0.0, 0.0], "
     "[-1.0, -1.0, 0.0]]"), r"`formation.offsets\[0\]\[2\]` must be a finite number"),
    ("[[fault]]\nagent = 1\neta = nan", r"`fault\[0\].eta` must be a finite number"),
    ("[disturbance]\nnoise_sigma = [1.0, \"a\", 0.0]",
     r"`disturbance.noise_sigma\[1\]` must be of type float; got 'a'"),
    ("[controller]\ndu_max = [0.3, \"x\", 0.1]", r"`controller.du_max\[1\]` must be of type float"),
    ("[formation]\nleaders = [0.5]", r"`formation.leaders\[0\]` must be of type int; got 0.5"),
    ("[plant]\nfmu_states = [1, 2]", r"`plant.fmu_states\[0\]` must be of type str; got 1"),
    ("[formation]\noffsets = [1.0, 2.0]", r"`formation.offsets\[0\]` must be of type list"),
    ("[fault]\nagent = 1", r"`fault` must be an array of tables \(\[\[fault\]\] sections\)"),
    ("fault = [1, 2]", r"`fault` must be an array of tables"),
    ("reference = 3", r"scenario key `reference` must be a table; got 3"),
    ("[plant]\nfmu_version = 4", r"`plant.fmu_version` must be one of \(2, 3\); got 4"),
    ("seed = -5", r"`seed` must be >= 0; got -5"),
    ("[disturbance]\nnoise_sigma = [-1.0, 0.0, 0.0]", r"`disturbance.noise_sigma` must be >= 0"),
    ("[formation]\nsensing_range = -1.0", r"`formation.sensing_range` must be >= 0"),
    ("duration = 0.555", r"`duration` must be a whole number of steps `dt` = 0.01 s; got 0.555"),
    ("duration = 1e12", (r"`duration` / `dt` = 1e\+12 / 0.01 s mean 1e\+14 steps: a trace of "
                        r"about .* GiB for 4 agents; the limit is 2 GiB")),
    ("duration = 1e12\n[output]\nrecord_every = 1000\ndtype = \"float32\"",
     r"mean 1e\+14 steps \(recorded every 1000\): a trace of about 4.66e\+04 GiB for 4 agents"),
    ("[controller.tube]\nNp = 100000", (r"`controller.tube.Np` = 100000 means condensed MPC "
                                        r"matrices of "
                                  r"about .* MiB; the limit is 256 MiB")),
    ("[plant]\nsubsteps = 1000000", r"`plant.substeps` = 1000000 means 3e\+09 RK4 sub-steps"),
]


@pytest.mark.parametrize("text,match", BAD_SCENARIOS, ids=[m[:40] for _, m in BAD_SCENARIOS])
def test_bad_scenario_values_name_the_key(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text + "\n")
    with pytest.raises(ParameterError, match=match):
        load_scenario(path)


def test_overrides_are_checked_like_the_file():
    with pytest.raises(ParameterError, match=r"`duration` must be a finite number; got nan"):
        load_scenario("paper-noise", {"duration": float("nan")})
    with pytest.raises(ParameterError, match=r"`seed` must be >= 0; got -5"):
        load_scenario("paper-noise", {"seed": -5})


def test_unreadable_scenario_files_are_one_error(tmp_path, monkeypatch):
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(ParameterError, match=r"latin1.toml' is not UTF-8 text \(TOML must be\): "
                                             r"byte 11 is b'\\xe9'"):
        load_scenario(path)
    path.write_text('name = "x"\n')

    def refuse(self):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(type(path), "read_bytes", refuse)
    with pytest.raises(ParameterError, match=r"latin1.toml' cannot be read: Permission denied"):
        load_scenario(path)


# -- output folders --------------------------------------------------------------------------
def test_a_second_writer_fails_at_once(tmp_path):
    busy = (r"`--out` '.*out' is being written by another hycosim command "
            rf"\(pid {os.getpid()}\)")
    with OutputDir(tmp_path / "out", ["a.txt"]), pytest.raises(HycosimError, match=busy):
        OutputDir(tmp_path / "out", ["a.txt"]).open()
    with OutputDir(tmp_path / "out", ["a.txt"], force=True):  # released: the next one may
        pass


def test_files_appear_only_at_commit_and_a_rerun_never_mixes(tmp_path):
    out = tmp_path / "out"
    with OutputDir(out, ["summary.json", "figures", "trace.csv"], last="summary.json") as od:
        (od.staging / "trace.csv").write_text("old")
        (od.staging / "figures").mkdir()
        (od.staging / "figures" / "f.png").write_text("old")
        (od.staging / "summary.json").write_text("{}")
        assert not (out / "trace.csv").exists()  # nothing under a final name before commit
    (out / "notes.txt").write_text("the user's")
    with pytest.raises(ParameterError, match=r"holds the results of an earlier run \(figures, "
                                             r"summary.json, trace.csv\); pass --force"):
        OutputDir(out, ["summary.json", "figures", "trace.csv"]).open()
    with OutputDir(out, ["summary.json", "figures", "trace.csv"], force=True,
                   last="summary.json") as od:
        (od.staging / "summary.json").write_text('{"new": 1}')
        assert (out / "figures").exists()  # the old results stay until the commit
    names = sorted(p.name for p in out.iterdir())
    assert names == [".hycosim-files", ".hycosim.lock", "notes.txt", "summary.json"]
    assert json.loads((out / ".hycosim-files").read_text()) == ["summary.json"]


def test_a_failing_writer_leaves_the_earlier_results_as_they_were(tmp_path):
    out = tmp_path / "out"
    with OutputDir(out, ["r.txt"]) as od:
        (od.staging / "r.txt").write_text("first")
    with pytest.raises(RuntimeError, match="boom"), OutputDir(out, ["r.txt"], force=True) as od:
        (od.staging / "r.txt").write_text("half")
        raise RuntimeError("boom")
    assert (out / "r.txt").read_text() == "first"
    assert not list(out.glob(".staging-*"))


def test_bad_output_folders_are_one_error(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(ParameterError, match=r"`--out` must name a folder; got ''"):
        OutputDir("", [])
    with pytest.raises(ParameterError, match=r"`--out` '.*file' exists and is not a folder"):
        OutputDir(tmp_path / "file", []).open()
    with pytest.raises(ParameterError, match=r"`--out` '.*file/sub' cannot be written: "
                                             r"Not a directory"):
        OutputDir(tmp_path / "file" / "sub", []).open()


def test_strict_json_turns_non_finite_numbers_into_null():
    text = strict_json({"a": np.float64(np.inf), "b": [1.0, np.nan], "c": np.arange(2)})
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": [0, 1]}


# -- loss of control (DESIGN D16) ------------------------------------------------------------
class _Params:
    Izz = 0.04


def _agent_trace(n: int = 101) -> tuple[Trace, dict]:
    """One agent hovering in its slot at the origin, yaw torque bound of the x500."""
    tr = Trace(np.arange(n) * 0.01, {"reference": np.zeros((n, 9)),
                                     "agent0.state": np.zeros((n, 12)),
                   "agent0.attitude_ref": np.zeros((n, 3))})
    info = RunInfo(offsets=np.zeros((1, 3)), torque_bounds=np.array([0.1, 0.1, 0.031392]),
                   params=_Params())
    return tr, info


def test_control_is_kept_in_a_quiet_trace():
    tr, info = _agent_trace()
    assert control_report(tr, info) == [{"agent": 0, "kept": True, "lost_at_s": None,
                                         "reason": None, "vehicle": None, "formation": None}]


@pytest.mark.parametrize("col,inside,value,reason,kind,bound", [
    (8, ATTITUDE_ERROR_LIMIT_RAD * 0.9999, ATTITUDE_ERROR_LIMIT_RAD * 1.01,
     "attitude error (yaw) 0.35256 > 0.34907 rad", "vehicle", ATTITUDE_ERROR_LIMIT_RAD),
    (11, 0.74, 0.75, "yaw rate 0.75 > 0.7402 rad/s", "vehicle", pytest.approx(0.7402, abs=1e-4)),
    (0, POSITION_ERROR_LIMIT_M, POSITION_ERROR_LIMIT_M + 0.5, "distance from slot 5.5 > 5 m",
     "formation", POSITION_ERROR_LIMIT_M),
    (3, 1e300, np.nan, "non-finite state", "vehicle", None),
])
def test_control_is_lost_at_the_first_sample_past_a_bound(col, inside, value, reason, kind,
                                                          bound):
    tr, info = _agent_trace()
    tr["agent0.state"][39, col] = inside  # just inside: still in control
    tr["agent0.state"][40:, col] = value
    rep = control_report(tr, info)[0]
    assert {k: rep[k] for k in ("agent", "kept", "lost_at_s", "reason")} == {
        "agent": 0, "kept": False, "lost_at_s": pytest.approx(0.40), "reason": reason}
    other = "formation" if kind == "vehicle" else "vehicle"
    assert rep[other] is None and rep[kind]["reason"] == reason
    assert rep[kind]["t"] == pytest.approx(0.40) and rep[kind]["threshold"] == bound


def test_the_yaw_rate_limit_is_the_rate_the_torque_bound_can_still_stop():
    """From psi_dot = w, full torque tau/Izz stops the yaw after w^2 / (2 tau / Izz) rad."""
    w = yaw_rate_limit(RunInfo(torque_bounds=np.array([0, 0, 0.031392]), params=_Params()))
    assert w ** 2 / (2 * 0.031392 / 0.04) == pytest.approx(ATTITUDE_ERROR_LIMIT_RAD, rel=1e-12)
    assert w == pytest.approx(0.7402, abs=1e-4)


def test_attitude_error_wraps_so_a_full_turn_is_not_an_error():
    tr, info = _agent_trace()
    tr["agent0.state"][:, 8] = 2 * np.pi
    assert control_report(tr, info)[0]["kept"]


def test_sensing_range_that_isolates_everyone_is_a_warning():
    sc = load_scenario("paper-noise", {"duration": 0.5, "formation.sensing_range": 1e-9})
    s = simulate_scenario(sc, "mpc")[1]
    assert s["status"] == "ok" and len(s["warnings"]) == 1
    assert s["warnings"][0].startswith("`formation.sensing_range` = 1e-09 m isolates every "
                                       "agent for 0.5 s of the run (first from t = 0 s)")
    calm = simulate_scenario(load_scenario("paper-noise", {"duration": 0.5}), "mpc")[1]
    assert calm["warnings"] == []


@pytest.mark.parametrize("layout,port", [("fleet", "state"), ("agents", "state0")])
def test_a_failing_run_returns_its_partial_trace_and_a_failed_summary(layout, port):
    sc = load_scenario("paper-noise", {"duration": 1.0, "disturbance.constant": [0, 1e308, 0],
                                       "disturbance.constant_start": 0.5})
    with np.errstate(over="ignore", invalid="ignore"):
        tr, s, _ = simulate_scenario(sc, "mpc", layout=layout)
    assert s["status"] == "failed" and s["t_reached"] == pytest.approx(0.49)
    assert tr.t[-1] == pytest.approx(0.49) and np.isfinite(tr["agent0.state"]).all()
    e = s["error"]
    assert (e["block"], e["port"], e["agent"], e["t"]) == ("plant", port, 0,
                                                           pytest.approx(0.5))
    assert "became non-finite in the step from t = 0.5 s" in e["message"]


def test_missing_c_compiler_is_one_error(monkeypatch, tmp_path):
    from hycosim.fmus import build

    with pytest.raises(HycosimError, match=r"no C compiler: '/no/such/cc' \(from `cc`\) is not "
                                           r"on the PATH; install gcc or set CC"):
        build.build_fmu(2, tmp_path, cc="/no/such/cc")
    from hycosim.automaton import native

    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setattr(build.shutil, "which", lambda name: None)
    # the finder searches the PATH once per CC and PATH, and finds each compiler once
    monkeypatch.setattr(native, "_FOUND", {})
    monkeypatch.setattr(native, "_COMPILERS", {})
    with pytest.raises(HycosimError, match=r"no C compiler: cc or gcc is not on the PATH"):
        build.build_fmu(3, tmp_path)
