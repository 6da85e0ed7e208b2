"""The ``hycosim`` command line on bad input, failing, diverging, interrupted and concurrent
runs: exit codes, the first line of stderr, and what is left in ``--out``."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from hycosim.automaton import Trace
from hycosim.studies.cli import main

from tests.helpers import ROOT


def _cli(capsys, *argv) -> tuple[int, list[str]]:
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err.splitlines()
    assert not any("Traceback" in line for line in err)
    return rc, err


def _strict(path: Path) -> dict:
    def refuse(name):
        raise ValueError(f"non-strict JSON constant {name}")

    return json.loads(path.read_text(), parse_constant=refuse)


def _toml(tmp_path: Path, text: str | bytes, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return p


# -- start-up: a command imports its own module and what it needs, nothing else -------------
def test_help_lists_every_command_and_a_command_registers_its_module_alone(capsys):
    from hycosim.studies.cli import _COMMANDS, _parser

    def commands(argv):
        (sub,) = [a for a in _parser(argv)._actions if a.dest == "command"]
        return list(sub.choices)

    assert commands([]) == commands(["--help"]) == commands(["rn"]) == list(_COMMANDS)
    for name in _COMMANDS:  # the table names the command its module registers
        assert commands([name, "--help"]) == [name]
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    out = capsys.readouterr().out
    assert exc.value.code == 0 and all(f"\n    {name}" in out for name in _COMMANDS)
    with pytest.raises(SystemExit) as exc:
        main(["rn"])
    err = capsys.readouterr().err.splitlines()[-1]
    assert exc.value.code == 2 and err.startswith("hycosim: error: argument COMMAND: invalid "
                                                  "choice: 'rn' (choose from 'run', 'sweep'")


def test_hycosim_run_without_figures_imports_no_plotting_graph_or_other_command(tmp_path):
    code = ("import sys; from hycosim.studies.cli import main; "
            f"rc = main(['run', 'paper-noise', '--duration', '0.1', '--no-figures', '--out', "
            f"{str(tmp_path / 'out')!r}]); print('\\nexit', rc, *sorted(sys.modules))")
    line = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, check=True).stdout.splitlines()[-1].split()
    assert line[:2] == ["exit", "0"]
    loaded = set(line[2:]) | {m.split(".")[0] for m in line[2:]}
    unneeded = {"matplotlib", "scipy", "networkx", "control", "pandas", "fmpy", "cvxpy", "csv",
                "difflib"} | {f"hycosim.studies.{m}" for m in (
                    "sweep", "paper.study", "stability_report", "animate", "fmu_cli", "ssp_cli",
                    "figures")}
    assert loaded & unneeded == set()
    assert {"numpy", "daqp", "hycosim.studies.run", "hycosim.studies.builder"} <= loaded


# -- bad input: one line naming the key or argument, exit 2, nothing run ---------------------
BAD_RUNS = [
    (["--seed", "-5"], "scenario key `seed` must be >= 0; got -5."),
    (["--duration", "nan"], "scenario key `duration` must be a finite number; got nan."),
    (["--duration", "0.555"], "scenario key `duration` must be a whole number of steps"),
    (["--duration", "1e12"], ("scenario keys `duration` / `dt` = 1e+12 / 0.01 s mean 1e+14 "
                             "steps")),
    (["--plant", "plant.txt"], "`--plant` must be python, fmu or a path ending in .fmu"),
    (["--out", ""], "`--out` must name a folder; got ''."),
    (["--out", "/proc/hycosim-x"], "`--out` '/proc/hycosim-x' cannot be written"),
]


@pytest.mark.parametrize("args,first", BAD_RUNS, ids=[" ".join(a) for a, _ in BAD_RUNS])
def test_bad_arguments_are_one_line(tmp_path, capsys, args, first):
    base = ["run", "paper-noise", "--no-figures"] + ([] if "--out" in args else
                                                     ["--out", tmp_path / "out"])
    rc, err = _cli(capsys, *base, *args)
    assert rc == 2 and len(err) == 1 and err[0].startswith("hycosim run: error: " + first)


BAD_FILES = [
    (b'name = "caf\xe9"\n', "is not UTF-8 text (TOML must be): byte 11 is b'\\xe9'."),
    ("[fault]\nagent = 1\n", "scenario key `fault` must be an array of tables"),
    ("[disturbance]\nnoise_sigma = [1.0, \"a\", 0.0]\n",
     "scenario key `disturbance.noise_sigma[1]` must be of type float; got 'a'."),
    ("[plant]\nfmu_version = 4\n", "scenario key `plant.fmu_version` must be one of (2, 3)"),
    ("[controller.mpc]\nNp = 100000\n", "scenario key `controller.mpc.Np` = 100000 means "
                                          "condensed"),
    ("[plant]\nsubsteps = 1000000\n", "scenario key `plant.substeps` = 1000000 means 3e+09"),
    ("dt = nan\n", "scenario key `dt` must be a finite number; got nan."),
    ("[formation]\nsensing_range = inf\n", ("scenario key `formation.sensing_range` must be a "
                                          "finite number; got inf.")),
]


@pytest.mark.parametrize("text,first", BAD_FILES, ids=[f[:30] for _, f in BAD_FILES])
def test_bad_scenario_files_are_one_line(tmp_path, capsys, text, first):
    rc, err = _cli(capsys, "run", _toml(tmp_path, text), "--out", tmp_path / "out")
    assert rc == 2 and len(err) == 1 and err[0].startswith("hycosim run: error: ")
    assert first in err[0]
    assert not (tmp_path / "out").exists()  # refused before the output folder was touched


def test_out_that_is_a_file_or_a_read_only_folder_is_refused_before_running(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    rc, err = _cli(capsys, "run", "paper-noise", "--out", tmp_path / "file")
    assert rc == 2 and err == [(f"hycosim run: error: `--out` '{tmp_path / 'file'}' exists and "
                               f"is not a folder.")]
    if os.geteuid() == 0:
        pytest.skip("root may write into a read-only folder")
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o555)
    rc, err = _cli(capsys, "run", "paper-noise", "--out", ro / "out")
    assert rc == 2 and err[0].endswith("cannot be written: Permission denied.")


def test_missing_c_compiler_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("CC", "/no/such/cc")
    rc, err = _cli(capsys, "fmu", "build", "--out", tmp_path)
    assert rc == 2 and err == [("hycosim fmu: error: no C compiler: '/no/such/cc' (from $CC) "
                               "is not on the PATH; install gcc or set CC to a C compiler.")]


# -- used output folders --------------------------------------------------------------------
def test_a_rerun_refuses_without_force_and_replaces_everything_with_it(tmp_path, capsys):
    out = tmp_path / "out"
    assert _cli(capsys, "run", "paper-noise", "--duration", "0.5", "--out", out,
                "--format", "npz,csv")[0] == 0
    assert (out / "figures").is_dir() and (out / "trace.csv").is_file()
    rc, err = _cli(capsys, "run", "paper-noise", "--duration", "0.3", "--out", out)
    assert rc == 2 and len(err) == 1 and "holds the results of an earlier run" in err[0] \
        and "pass --force to replace them" in err[0]
    assert _strict(out / "summary.json")["t_reached"] == 0.5  # untouched
    rc, _ = _cli(capsys, "run", "paper-noise", "--duration", "0.3", "--out", out, "--force",
                 "--no-figures")
    assert rc == 0 and not (out / "figures").exists()  # no old figures beside the new trace
    assert _strict(out / "summary.json")["t_reached"] == 0.3
    assert Trace.load_npz(out / "trace.npz").t[-1] == pytest.approx(0.3)
    # the default format is npz alone: the earlier run's CSV files are gone with it
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == \
        ["scenario.toml", "summary.json", "trace.npz"]


def test_stability_and_study_refuse_a_used_out_too(tmp_path, capsys):
    out = tmp_path / "st"
    assert _cli(capsys, "stability", "--out", out)[0] == 0
    rc, err = _cli(capsys, "stability", "--out", out, "--k1", "2")
    assert rc == 2 and "hycosim stability: error: `--out`" in err[0] and "--force" in err[0]
    assert _cli(capsys, "stability", "--out", out, "--k1", "2", "--force")[0] == 0
    assert json.loads((out / "report.json").read_text())["k1"] == 2.0
    study = tmp_path / "study"
    study.mkdir()
    (study / "claims.json").write_text("[]")
    rc, err = _cli(capsys, "study", "paper", "--out", study)
    assert rc == 2 and err[0].startswith("hycosim study: error: `--out`") and \
        "(claims.json)" in err[0]


# -- runs that end badly keep what they have and say how they ended -------------------------
def test_paper_fault_loses_yaw_control_of_agent_1_and_exits_3(tmp_path, capsys):
    out = tmp_path / "out"
    rc, err = _cli(capsys, "run", "paper-fault", "--duration", "15", "--out", out,
                   "--no-figures")
    assert rc == 3
    assert err == [("hycosim run: lost control: agent 1 at t = 13.57 s (attitude error (yaw) "
                   "0.34912 > 0.34907 rad)")]
    s = _strict(out / "summary.json")
    assert s["status"] == "lost-control" and s["t_reached"] == 15.0
    assert [c["kept"] for c in s["control"]] == [True, False, True, True]


def test_a_run_whose_state_goes_non_finite_keeps_its_partial_trace(tmp_path, capsys):
    sc = _toml(tmp_path, "duration = 1.0\n[disturbance]\nconstant = [0.0, 1e308, 0.0]\n"
                         "constant_start = 0.5\n")
    out = tmp_path / "out"
    rc, err = _cli(capsys, "run", sc, "--out", out, "--format", "npz,csv")
    assert rc == 1 and err == [
        ("hycosim run: failed: fleet 'plant': the state of agent(s) [0, 1, 2, 3] became "
        f"non-finite in the step from t = 0.5 s. (partial trace to t = 0.49 s in {out})")]
    s = _strict(out / "summary.json")
    assert s["status"] == "failed" and s["t_reached"] == pytest.approx(0.49)
    assert {k: s["error"][k] for k in ("block", "agent", "t")} == {"block": "plant", "agent": 0,
                                                                    "t": 0.5}
    for tr in (Trace.load_npz(out / "trace.npz"), Trace.load_csv(out / "trace.csv")):
        assert len(tr) == 50 and tr.t[-1] == pytest.approx(0.49)


def test_a_diverging_run_is_lost_control_with_strict_json(tmp_path, capsys):
    sc = _toml(tmp_path, "duration = 0.5\n[disturbance]\nnoise_sigma = [1e200, 0.0, 0.0]\n")
    rc, err = _cli(capsys, "run", sc, "--out", tmp_path / "out", "--no-figures")
    assert rc == 3 and len(err) == 1 and err[0].startswith("hycosim run: lost control: agent 0 "
                                                           "at t = 0.01 s (attitude error (")
    s = _strict(tmp_path / "out" / "summary.json")  # would raise on Infinity or NaN
    assert s["status"] == "lost-control" and s["metrics"]["rms_attitude_error_rad"][0] is None


def test_sensing_range_isolating_everyone_warns_on_stderr(tmp_path, capsys):
    sc = _toml(tmp_path, "duration = 0.3\n[formation]\nsensing_range = 1e-9\n")
    rc, err = _cli(capsys, "run", sc, "--out", tmp_path / "out", "--no-figures")
    assert rc == 0 and err == [("hycosim run: warning: `formation.sensing_range` = 1e-09 m "
                               "isolates every agent for 0.3 s of the run (first from t = 0 s): "
                               "no agent sees a neighbour, so the followers fly without the "
                               "formation law's coupling.")]
    assert _strict(tmp_path / "out" / "summary.json")["warnings"] == [err[0][22:]]


# -- signals and concurrent writers (real processes) ----------------------------------------
def _start(out: Path, duration: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hycosim.studies.cli", "run", "paper-noise",
                             "--duration", str(duration), "--out", str(out), "--no-figures",
                             "--progress"], cwd=ROOT, stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL)


def _wait_for_progress(p: subprocess.Popen, percent: float) -> None:
    """Read the progress lines ('simulate: 3000/120000 steps, ...') until they show
    ``percent`` of the steps done, so the run is surely past building its diagram and still
    stepping (a share of the run, not seconds: the stepping speed differs between machines)."""
    buf = b""
    while True:
        line = p.stderr.readline()
        assert line, f"the run ended before {percent} % of its steps: {buf.decode()[-200:]!r}"
        buf += line
        m = re.search(rb"simulate: (\d+)/(\d+) steps", line)
        if m and 100 * int(m.group(1)) / int(m.group(2)) >= percent:
            return


DURATION = 18000.0


def test_sigint_and_sigterm_stop_at_a_step_boundary_with_a_loadable_partial_trace(tmp_path):
    # 18000 s of flight (seconds of stepping at 1000x real time; 1200 s stepped in 1.2 s,
    # before its first progress line), signalled at 10 % (SIGINT) and 3 % (SIGTERM) of its
    # steps; one after the other, so neither runs on unwatched while the other is waited for
    runs = {}
    for sig, name, percent in ((signal.SIGINT, "int", 10.0), (signal.SIGTERM, "term", 3.0)):
        p = runs[sig] = _start(tmp_path / name, DURATION)
        _wait_for_progress(p, percent)
        p.send_signal(sig)
    for sig, p in runs.items():
        rest = p.communicate(timeout=60)[1].decode().split("\r")[-1].splitlines()
        out = tmp_path / ("int" if sig == signal.SIGINT else "term")
        assert p.returncode == 128 + sig
        s = _strict(out / "summary.json")
        assert s["status"] == "interrupted" and s["signal"] == sig.name
        assert 0 < s["t_reached"] < DURATION
        first = next(line for line in rest if line.startswith("hycosim"))
        assert first == (f"hycosim run: interrupted by {sig.name} at t = {s['t_reached']:.6g} s "
                         f"(partial trace in {out})")
        tr = Trace.load_npz(out / "trace.npz")
        assert tr.t[-1] == pytest.approx(s["t_reached"]) and tr.meta["stopped"]
        assert len(tr) == round(s["t_reached"] / 0.01) + 1


def test_two_concurrent_runs_into_one_out_one_fails_at_once(tmp_path, capsys):
    out = tmp_path / "out"
    first = _start(out, 600)  # most of its stepping left when the second one starts
    _wait_for_progress(first, 2.0)
    rc, err = _cli(capsys, "run", "paper-noise", "--duration", "0.5", "--out", out, "--force")
    assert rc == 2 and err == [(f"hycosim run: error: `--out` '{out}' is being written by another "
                               f"hycosim command (pid {first.pid}); wait for it or choose "
                               f"another folder.")]
    first.communicate(timeout=120)
    assert first.returncode == 0
    assert _strict(out / "summary.json")["status"] == "ok"
    assert Trace.load_npz(out / "trace.npz").t[-1] == pytest.approx(600.0)
    assert not list(out.glob(".staging-*"))


def test_a_signal_while_the_diagram_is_built_ends_at_once_with_a_summary(tmp_path, capsys,
                                                                          monkeypatch):
    import hycosim.studies.simulation as simulation

    def build_then_signal(*args, **kwargs):  # the signal arrives before a master exists
        os.kill(os.getpid(), signal.SIGINT)
        raise AssertionError("the handler should have aborted the build")

    monkeypatch.setattr(simulation, "simulate_scenario", build_then_signal)
    out = tmp_path / "out"
    rc, err = _cli(capsys, "run", "paper-noise", "--out", out)
    assert rc == 130 and err == ["hycosim run: interrupted by SIGINT before the first step; "
                                 "nothing ran"]
    assert _strict(out / "summary.json")["t_reached"] is None
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


@pytest.mark.parametrize("exc,rc,line", [
    (KeyboardInterrupt(), 130, "hycosim study: interrupted by SIGINT; nothing written"),
    (OSError(28, "No space left on device"), 1,
     "hycosim study: error: [Errno 28] No space left on device (writing into {out!r})"),
])
def test_other_commands_end_in_one_line_too(tmp_path, capsys, monkeypatch, exc, rc, line):
    import hycosim.studies.paper.study as study

    def fail(*args, **kwargs):
        raise exc

    monkeypatch.setattr(study, "run_study", fail)
    assert _cli(capsys, "study", "paper", "--out", tmp_path) == (
        rc, [line.format(out=str(tmp_path))])


def test_sigterm_outside_a_run_raises_like_ctrl_c_and_exits_143(tmp_path, capsys, monkeypatch):
    import hycosim.studies.paper.study as study

    monkeypatch.setattr(study, "run_study", lambda *a, **k: os.kill(os.getpid(), signal.SIGTERM))
    assert _cli(capsys, "study", "paper", "--out", tmp_path) == (
        143, ["hycosim study: interrupted by SIGTERM; nothing written"])
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_a_block_that_asks_to_terminate_ends_the_run_with_status_and_exit_4(tmp_path,
                                                                            monkeypatch, capsys):
    """An FMU plant asking to stop (here the plant, made to raise what FMUBlock raises):
    exit 4, one stderr line with time and block, the trace kept up to that time."""
    from hycosim.automaton.exceptions import SimulationTerminated
    from hycosim.components.quadrotor.plant import QuadrotorFleet

    step = QuadrotorFleet.do_step

    def stopping(self, t, h):
        if t >= 0.3 - 1e-9:
            raise SimulationTerminated("the FMU asked to stop", t=t + h, block=self.name,
                                       reason="fuel empty")
        step(self, t, h)

    monkeypatch.setattr(QuadrotorFleet, "do_step", stopping)  # (keeps the plant in Python)
    out = tmp_path / "run"
    rc = main(["run", "paper-noise", "--duration", "1", "--out", str(out), "--no-figures"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 4
    assert err[-1].startswith("hycosim run: terminated at t = 0.31 s by block 'plant': "
                              "fuel empty")
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "terminated" and s["end"]["reason"] == "fuel empty"
    # the last sample is at the termination time (issue 23), the others' outputs held
    assert Trace.load_npz(out / "trace.npz").t[-1] == pytest.approx(0.31)


def test_default_figures_are_one_overview_and_all_adds_the_detailed_ones(tmp_path):
    base = ["run", "paper-noise", "--duration", "1"]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    assert sorted(p.name for p in (tmp_path / "a" / "figures").iterdir()) == ["overview.png"]
    assert main([*base, "--figures", "all", "--out", str(tmp_path / "b")]) == 0
    assert sorted(p.name for p in (tmp_path / "b" / "figures").iterdir()) == \
        ["attitude_error.png", "modes.png", "overview.png", "positions.png", "torque_agent0.png"]
    import matplotlib.pyplot as plt

    assert plt.get_fignums() == []  # no pyplot figure left open


def test_set_reaches_the_stability_report_and_names_what_does_not_apply(tmp_path, capsys):
    assert main(["stability", "--topology", "ring", "--agents", "5", "--set", "formation.k2=3",
                 "--out", str(tmp_path / "s")]) == 0
    assert json.loads((tmp_path / "s" / "report.json").read_text())["k2"] == 3.0
    capsys.readouterr()
    assert main(["stability", "--set", "controller.hybrid.eps=1", "--out",
                 str(tmp_path / "t")]) == 2
    assert capsys.readouterr().err.startswith(
        "hycosim stability: error: `--set` 'controller.hybrid.eps': without --attitude only "
        "formation.topology, ")


@pytest.mark.parametrize("command", ["run", "sweep", "study", "stability", "fmu", "animate",
                                     "run-ssp"])
def test_every_help_text_ends_its_sentences(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    description = text.split("\n\n")[1]
    assert description.startswith(f"hycosim {command}") and description.rstrip()[-1] in ".)", \
        description


@pytest.mark.parametrize("argv,alt", [(["run", "paper-noise", "--record-every"], ""),
                                      (["sweep", "paper-seeds", "--batch"], " or 'auto'")])
@pytest.mark.parametrize("bad", ["0", "-2", "x", "1.5"])
def test_positive_int_options_share_one_parser(capsys, argv, alt, bad):
    with pytest.raises(SystemExit) as e:
        main([*argv, bad])
    assert e.value.code == 2
    err = capsys.readouterr().err.splitlines()[-1]
    assert err.endswith(f"must be an int >= 1{alt}; got {bad!r}")


def test_positive_int_returns_the_int_or_the_word():
    from hycosim.studies.cli import positive_int

    assert positive_int()("3") == 3 and positive_int("auto")("auto") == "auto"
    assert positive_int("auto")("12") == 12
