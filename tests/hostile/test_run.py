"""``hycosim run --isolate`` with an FMU that segfaults, aborts, exits or hangs in doStep:
one line and a failed summary, never hycosim's own death or exit code; a truncated FMU
binary is one line and exit 2 before anything loads it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hycosim.studies.cli import main
from hycosim.studies.isolate import GRACE_S

from tests.helpers import ROOT, session_processes, wait_until

linux = pytest.mark.skipif(not sys.platform.startswith("linux"),
                           reason="the crashing test FMU is built on Linux only")


def _scenario(tmp_path: Path, fmu: Path, mode: int, at: float = 0.05) -> Path:
    p = tmp_path / f"crash{mode}.toml"
    p.write_text(f'duration = 0.3\n[plant]\nkind = "fmu"\nfmu = "{fmu}"\nfmu_check = false\n'
                 f'fmu_parameters = {{ crash_time = {at}, crash_mode = {mode} }}\n')
    return p


@linux
@pytest.mark.parametrize("mode, what", [(1, "died of SIGSEGV (Segmentation fault)"),
                                        (2, "died of SIGABRT (Aborted)"),
                                        (4, "exited with code 3")])
def test_an_isolated_fmu_crash_is_one_line_and_a_failed_summary(crasher, tmp_path, capfd,
                                                                mode, what):
    out = tmp_path / "o"
    assert main(["run", str(_scenario(tmp_path, crasher, mode)), "--isolate", "--no-figures",
                 "--out", str(out)]) == 1  # exit(3) is not read as "lost control"
    err = [x for x in capfd.readouterr().err.splitlines() if x.startswith("hycosim")]
    assert err == [f"hycosim run: failed: the process of scenario 'custom' {what} (FMU "
                   f"{crasher}) (no sample in {out})"]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and what in s["error"]["message"]


@linux
def test_an_isolated_hanging_do_step_ends_at_its_time_limit(crasher, tmp_path, capsys):
    out = tmp_path / "o"
    t0 = time.monotonic()
    assert main(["run", str(_scenario(tmp_path, crasher, 3)), "--isolate", "--timeout", "3",
                 "--no-figures", "--out", str(out)]) == 1
    assert time.monotonic() - t0 < 3 + 20  # the limit, plus the child's start
    assert capsys.readouterr().err.splitlines() == [
        f"hycosim run: failed: scenario 'custom' exceeded its wall-clock limit of 3 s and was "
        f"killed (FMU {crasher}) (no sample in {out})"]


@linux
def test_sigint_ends_an_isolated_run_hung_in_do_step(crasher, tmp_path):
    out = tmp_path / "o"
    p = subprocess.Popen([sys.executable, "-m", "hycosim.studies.cli", "run",
                          str(_scenario(tmp_path, crasher, 3, at=0.0)), "--isolate",
                          "--no-figures", "--out", str(out)], cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, stderr=subprocess.PIPE,
                         text=True)

    def fmu_loaded():  # the child has mapped the FMU's library: its first doStep hangs
        for kid in Path(f"/proc/{p.pid}/task/{p.pid}/children").read_text().split():
            try:
                if "crasher" in Path(f"/proc/{kid}/maps").read_text():
                    return True
            except OSError:
                pass
        return p.poll() is not None

    wait_until(fmu_loaded, 120, "the FMU loaded in the child")
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    err = p.communicate(timeout=60)[1]
    assert time.monotonic() - t0 < GRACE_S + 2.0
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1].startswith("hycosim run: interrupted by SIGINT")
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"


@linux
def test_a_truncated_fmu_binary_is_one_line_and_exit_2(crasher, tmp_path, capsys):
    bad = tmp_path / "truncated.fmu"
    with zipfile.ZipFile(crasher) as src, zipfile.ZipFile(bad, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename.endswith(".so"):
                so, data = info.filename, data[: len(data) // 3]
            dst.writestr(info, data)
    out = tmp_path / "o"
    assert main(["run", str(_scenario(tmp_path, bad, 0)), "--no-figures", "--out",
                 str(out)]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"hycosim run: error: `plant.fmu` '{bad}': its binary '{so}' is "
                           f"truncated: ") and line.endswith("rebuild or copy it again.")
    assert not out.exists()  # refused before anything ran or was written


@pytest.mark.parametrize("text", ["[1, 2, 3, 4]", "[[0, 1], [1, 2], [2, 3], [3, 0]]",
                                  '[{"source": 0, "target": 1}]', "[]", '"ring"'])
def test_a_json_topology_of_the_wrong_shape_is_one_line_and_exit_2(tmp_path, capsys, text):
    topo = tmp_path / "t.json"
    topo.write_text(text)
    sc = tmp_path / "s.toml"
    sc.write_text(f'duration = 0.1\n[formation]\ntopology = "{topo}"\n')
    assert main(["run", str(sc), "--no-figures", "--out", str(tmp_path / "o")]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"hycosim run: error: scenario key `formation.topology`: topology "
                           f"file '{topo}', ")
    assert not (tmp_path / "o").exists()


def _in_pause(pid: int) -> bool:
    """The main thread of ``pid`` sleeps in pause(2) (the crasher's hang), or has ended."""
    try:
        call = Path(f"/proc/{pid}/task/{pid}/syscall").read_text().split()
        wchan = Path(f"/proc/{pid}/task/{pid}/wchan").read_text()
    except OSError:
        return True
    return (bool(call) and call[0] == "34" and sys.platform.startswith("linux")) \
        or "pause" in wchan


def _hanging_run(tmp_path: Path, crasher: Path, *extra: str) -> subprocess.Popen:
    """``hycosim run`` (in-process FMU) that hangs in doStep past t = 0.05 s, once it hangs."""
    p = subprocess.Popen([sys.executable, "-m", "hycosim.studies.cli", "run",
                          str(_scenario(tmp_path, crasher, 3, at=0.05)), "--no-figures",
                          *extra], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                         stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    wait_until(lambda: p.poll() is not None or _in_pause(p.pid), 120, "the run hung in doStep")
    assert p.poll() is None, p.communicate()
    return p


@linux
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_ends_a_run_hung_in_do_step_within_5_s_with_its_partial_trace(
        crasher, tmp_path, sig):
    from hycosim.automaton import Trace

    out = tmp_path / "o"
    p = _hanging_run(tmp_path, crasher, "--out", str(out))
    t0 = time.monotonic()
    p.send_signal(sig)
    err = p.communicate(timeout=60)[1]
    assert time.monotonic() - t0 < 5.0
    assert p.returncode == 128 + sig, err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["signal"] == sig.name
    assert s["end"]["reason"] == "no return" and s["end"]["block"]
    assert f"block {s['end']['block']!r} did not return" in s["error"]["message"]
    tr = Trace.load_npz(out / "trace.npz")
    # the samples of the steps before the hung one: t = 0 .. 0.05 on the 0.01 s grid
    assert tr.t[-1] == pytest.approx(s["t_reached"]) and 0.04 <= tr.t[-1] <= 0.05 + 1e-9
    assert np.all(np.isfinite(tr["state"]))
    line = err.strip().splitlines()[-1]
    assert line.startswith(f"hycosim run: interrupted by {sig.name} at t = ") and \
        "did not return within" in line, err


@linux
def test_kill_9_of_an_isolated_run_leaves_no_process_behind_within_10_s(crasher, tmp_path):

    p = subprocess.Popen([sys.executable, "-m", "hycosim.studies.cli", "run",
                          str(_scenario(tmp_path, crasher, 3, at=0.0)), "--isolate",
                          "--no-figures", "--out", str(tmp_path / "o")], cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, stderr=subprocess.PIPE,
                         start_new_session=True)

    def hung_child() -> bool:
        kids = Path(f"/proc/{p.pid}/task/{p.pid}/children").read_text().split()
        return any(_in_pause(int(k)) for k in kids if Path(f"/proc/{k}").exists())

    wait_until(lambda: p.poll() is not None or hung_child(), 120, "the child hung in doStep")
    assert p.poll() is None, p.communicate()
    p.kill()
    p.communicate(timeout=30)
    wait_until(lambda: not session_processes(p.pid), 10, "no process of the run's session left")


def _files(folder: Path) -> dict[str, bytes]:
    """The results in ``folder`` (not the lock file, which holds its writer's pid)."""
    return {p.name: p.read_bytes() for p in folder.iterdir()
            if p.is_file() and p.name != ".hycosim.lock"}


@pytest.mark.parametrize("hang", [False, True])
def test_an_interrupted_force_keeps_the_earlier_result(crasher, tmp_path, hang):
    """A complete run, then ``--force`` into the same folder stopped by SIGTERM part-way
    (at a step boundary, or hung in an FMU's doStep): the earlier files are untouched."""
    out = tmp_path / "o"
    quick = tmp_path / "quick.toml"
    quick.write_text("duration = 0.1\n")
    assert main(["run", str(quick), "--no-figures", "--out", str(out)]) == 0
    before = _files(out)
    if hang:
        if not sys.platform.startswith("linux"):
            pytest.skip("the crashing test FMU is built on Linux only")
        p = _hanging_run(tmp_path, crasher, "--out", str(out), "--force")
    else:
        slow = tmp_path / "slow.toml"
        # long enough that the signal, sent once the run is staged, always finds it under way
        # on a loaded machine (600 s of flight took 0.7 s and once ended first in CI);
        # recorded sparsely so the trace stays small if it ever ran to the end
        slow.write_text("duration = 36000.0\n[output]\nrecord_every = 1000\n")
        p = subprocess.Popen([sys.executable, "-m", "hycosim.studies.cli", "run", str(slow),
                              "--no-figures", "--force", "--out", str(out)], cwd=ROOT,
                             env={**os.environ, "PYTHONPATH": str(ROOT)},
                             stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        # its scenario.toml staged: the new run is under way
        wait_until(lambda: p.poll() is not None or any(out.glob(".staging-*/scenario.toml")),
                   120, "the new run staged")
    p.send_signal(signal.SIGTERM)
    err = p.communicate(timeout=60)[1]
    assert p.returncode == 143, err
    assert err.strip().splitlines()[-1].endswith(
        f"; the earlier result in {out} is kept (--force replaces it only with a complete "
        f"run)"), err
    assert _files(out) == before
    assert json.loads((out / "summary.json").read_text())["status"] == "ok"
    assert not list(out.glob(".staging-*"))


# ---------------------------------------------------------------------------- run-ssp

def _ssp(tmp_path: Path, fmu: Path, name: str, **parameters: float) -> Path:
    """An SSP of one crasher FMU ``q`` with ``parameters``, 0.3 s by default."""
    from hycosim.automaton import Diagram
    from hycosim.components.fmi import FMUBlock, write_ssp

    d = Diagram([FMUBlock("q", fmu, parameters=parameters)])
    d.default_experiment = (0.0, 0.3)
    return write_ssp(d, tmp_path / f"{name}.ssp")


@linux
def test_run_ssp_keeps_a_failed_summary_and_the_trace_when_an_fmu_fails(crasher, tmp_path,
                                                                        capsys):
    out = tmp_path / "o"
    # a mass of 0: the FMU's doStep returns fmi2Error at the first step
    assert main(["run-ssp", str(_ssp(tmp_path, crasher, "m0", m=0.0)), "--step", "0.01",
                 "--out", str(out)]) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("hycosim run-ssp: failed: step 0 (t = 0 s) failed in block 'q': "
                           "FMUError: ") and "fmi2DoStep returned Error" in line
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and s["error"]["block"] == "q" and s["t_reached"] is None
    assert (out / "trace.npz").is_file()


@linux
@pytest.mark.parametrize("mode, extra, what", [
    (1, [], "the process of the system 'm1.ssp' died of SIGSEGV (Segmentation fault)"),
    (4, [], "the process of the system 'm4.ssp' exited with code 3"),
    (3, ["--timeout", "3"], "the system 'm3.ssp' exceeded its wall-clock limit of 3 s and was "
                            "killed")])
def test_run_ssp_isolate_turns_a_crash_exit_or_hang_into_a_failed_run(crasher, tmp_path,
                                                                      capsys, mode, extra,
                                                                      what):
    out = tmp_path / "o"
    ssp = _ssp(tmp_path, crasher, f"m{mode}", crash_time=0.05, crash_mode=float(mode))
    assert main(["run-ssp", str(ssp), "--step", "0.01", "--isolate", *extra, "--out",
                 str(out)]) == 1
    assert capsys.readouterr().err.splitlines() == [
        f"hycosim run-ssp: failed: {what} (no sample in {out})"]
    assert json.loads((out / "summary.json").read_text())["status"] == "failed"


def test_run_ssp_timeout_needs_isolate(tmp_path, capsys):
    assert main(["run-ssp", str(tmp_path / "x.ssd"), "--timeout", "3"]) == 2
    assert "`--timeout` must be a number of seconds > 0, with --isolate; got 3.0 without " \
           "--isolate." in capsys.readouterr().err


@linux
@pytest.mark.parametrize("isolate", [False, True])
def test_sigterm_ends_run_ssp_hung_in_do_step_with_its_partial_trace(crasher, tmp_path,
                                                                     isolate):
    from hycosim.automaton import Trace

    out = tmp_path / "o"
    ssp = _ssp(tmp_path, crasher, "hang", crash_time=0.05, crash_mode=3.0)
    p = subprocess.Popen([sys.executable, "-m", "hycosim.studies.cli", "run-ssp", str(ssp),
                          "--step", "0.01", "--out", str(out),
                          *(["--isolate"] if isolate else [])], cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, stderr=subprocess.PIPE,
                         text=True)

    def hung() -> bool:
        kids = Path(f"/proc/{p.pid}/task/{p.pid}/children").read_text().split() \
            if isolate else [p.pid]
        return any(_in_pause(int(k)) for k in kids if Path(f"/proc/{k}").exists())

    wait_until(lambda: p.poll() is not None or hung(), 120, "the run hung in doStep")
    assert p.poll() is None, p.communicate()
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    err = p.communicate(timeout=60)[1]
    assert time.monotonic() - t0 < 5.0
    assert p.returncode == 143, err
    assert err.strip().splitlines()[-1].startswith(
        "hycosim run-ssp: interrupted by SIGTERM; block 'q' did not return after the signal")
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and 0.04 <= s["t_reached"] <= 0.05 + 1e-9
    assert Trace.load_npz(out / "trace.npz").t[-1] == pytest.approx(s["t_reached"])


@linux
def test_an_fmu_calling_exit_3_without_isolate_is_a_failed_run_and_exit_1(crasher, tmp_path):
    """exit(3) in doStep would end hycosim with the code the help gives to "lost control":
    the C library's exit hook saves the trace and a failed summary, and exits 1."""
    from hycosim.automaton import Trace

    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "hycosim.studies.cli", "run",
                        str(_scenario(tmp_path, crasher, 4, at=0.05)), "--no-figures", "--out",
                        str(out)], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 1, p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and s["error"]["block"]
    assert s["error"]["message"] == (f"block {s['error']['block']!r} called exit(3) during "
                                     f"its call, which would have ended hycosim with that "
                                     f"code")
    assert 0.04 <= Trace.load_npz(out / "trace.npz").t[-1] <= 0.05 + 1e-9
    assert p.stderr.strip().splitlines()[-1].startswith(
        f"hycosim run: failed: block {s['error']['block']!r} called exit(3) during its call")
