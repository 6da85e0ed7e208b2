"""Sweeps under hostile faults, with real processes: a case whose FMU segfaults, aborts,
exits or kills its worker, a run that hangs, SIGTERM / SIGINT whatever the workers do,
a full disk, a damaged row store, output folders of other commands, changed files."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies import sweep
from hycosim.studies.cli import main

from tests.helpers import ROOT, line_count, serial_pool, session_processes, wait_until

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the crashing test FMU is built on Linux only")


def _fmu_case(fmu: Path, mode: int) -> str:
    return (f'[[cases]]\n"plant.kind" = "fmu"\n"plant.fmu" = "{fmu}"\n"plant.fmu_check" = false\n'
            f'"plant.fmu_parameters" = {{ crash_time = 0.05, crash_mode = {mode} }}\n')


def _spec(tmp_path: Path, body: str, seeds: str = "[1]") -> Path:
    p = tmp_path / "spec.toml"
    p.write_text(f'base = "paper-noise"\nseeds = {seeds}\n[set]\nduration = 0.2\n{body}')
    return p


def _sweep(*args, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hycosim.studies.cli", "sweep", *map(str, args)],
                            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, **popen)


def _rows(out: Path) -> dict[tuple[int, int], dict]:
    rows = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    return {(r["case"], r["seed"]): r for r in rows}


def _workers(pid: int) -> set[int]:
    """The worker processes of the sweep ``pid`` (its spawned children, from Linux /proc)."""
    kids = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with open(task / "children") as fh:
            kids |= {int(x) for x in fh.read().split()}
    return {k for k in kids if b"spawn_main" in _cmdline(k)}


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


# ---------------------------------------------------------------------------- dying workers

def test_dying_and_hanging_workers_fail_their_case_only(crasher, tmp_path):
    """Cases: python; FMU segfault; FMU hangs (a worker killed from outside is the next
    test's; an FMU's exit(3) is test_hostile_run's)."""
    body = ('[[cases]]\n"plant.kind" = "python"\n' + _fmu_case(crasher, 1) +
            _fmu_case(crasher, 3))
    spec, out = _spec(tmp_path, body), tmp_path / "o"
    t0 = time.monotonic()
    # the limit leaves a loaded machine room for a worker's start and the 0.2 s runs
    p = _sweep(spec, "--out", out, "--workers", "2", "--timeout", "10", "--no-figures")
    _, err = p.communicate(timeout=180)
    wall = time.monotonic() - t0
    assert p.returncode == 1, err
    rows = _rows(out)
    assert len(rows) == 3 and rows[0, 1]["status"] == "ok"
    r = rows[1, 1]
    assert r["status"] == "failed" and r["error"].startswith(
        "WorkerDied: the worker process died of SIGSEGV (Segmentation fault) while running "
        "it (files read: "), r["error"]
    assert str(crasher) in r["error"]  # the FMU is named
    assert rows[2, 1]["error"] == ("TimeoutError: the run exceeded the wall-clock limit of "
                                   "10 s a run; its worker was killed")
    assert wall < 120  # the hang cost its limit, not forever
    assert err.strip().splitlines()[-1].startswith(
        "hycosim sweep: 2 of 3 runs failed (first: case 1 seed 1: WorkerDied: the worker "
        "process died of SIGSEGV")
    assert "| 1: kind=fmu, fmu=" in (out / "REPORT.md").read_text()


def test_a_worker_killed_by_hand_fails_its_case_and_the_sweep_goes_on(crasher, tmp_path):
    """SIGKILL from outside (as the OOM killer or ``kill -9`` does) to the one worker, hung
    in a case's FMU; the next case runs on a fresh worker."""
    body = _fmu_case(crasher, 3) + '[[cases]]\n"plant.kind" = "python"\n'
    spec, out = _spec(tmp_path, body), tmp_path / "o"
    p = _sweep(spec, "--out", out, "--workers", "1", "--no-figures")

    def hung() -> list[int]:  # the worker that mapped the FMU: in (or about to be in) doStep
        return [w for w in _workers(p.pid) if b"crasher" in _maps(w)]

    wait_until(lambda: hung() or p.poll() is not None, 120, "a worker with the FMU loaded")
    (worker,) = hung()
    os.kill(worker, signal.SIGKILL)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 1, err
    rows = _rows(out)
    assert rows[0, 1]["error"].startswith("WorkerDied: the worker process died of SIGKILL")
    assert rows[1, 1]["status"] == "ok"


def _maps(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/maps").read_bytes()
    except OSError:
        return b""


def test_retry_failed_with_resume_runs_the_failed_runs_again(tmp_path):
    from hycosim.studies.sweep.pool import failed_rows

    spec, out = _spec(tmp_path, "", "[1, 2]"), tmp_path / "o"

    def fails(batches):
        return contextlib.nullcontext(failed_rows(b, "WorkerDied: by hand") for b in batches)

    assert sweep.run_sweep(spec, out, executor=fails, figures=False, progress=False).done == 2
    with pytest.raises(ParameterError, match=r"`--retry-failed` .* needs --resume"):
        sweep.run_sweep(spec, out, retry_failed=True, executor=serial_pool, progress=False)
    res = sweep.run_sweep(spec, out, resume=True, executor=serial_pool, figures=False,
                          progress=False)
    assert [r["status"] for r in res.rows] == ["failed", "failed"]  # kept without the option
    res = sweep.run_sweep(spec, out, resume=True, retry_failed=True, executor=serial_pool,
                          figures=False, progress=False)
    assert [r["status"] for r in res.rows] == ["ok", "ok"] and line_count(out / "runs.jsonl") == 4


def test_sigterm_or_sigint_ends_a_sweep_within_5_s_whatever_the_workers_do(crasher, tmp_path):
    """Two sweeps at once, each with a worker dead (segfault; its successor waits) and one
    hung in doStep: SIGTERM to the one alone, SIGINT to the other's process group."""
    runs = {}
    for sig in (signal.SIGTERM, signal.SIGINT):
        d = tmp_path / sig.name
        d.mkdir()
        spec = _spec(d, _fmu_case(crasher, 1) + _fmu_case(crasher, 3))
        runs[sig] = (d / "o", _sweep(spec, "--out", d / "o", "--workers", "2", "--no-figures"))
    for out, p in runs.values():
        wait_until(lambda out=out, p=p: line_count(out / "runs.jsonl") >= 1 or p.poll() is not None,
                   120, "the row of the segfaulting case")
    for sig, (out, p) in runs.items():
        assert p.poll() is None
        workers = _workers(p.pid)
        t0 = time.monotonic()
        if sig == signal.SIGTERM:
            p.send_signal(sig)
        else:
            os.killpg(p.pid, sig)
        _, err = p.communicate(timeout=30)
        assert time.monotonic() - t0 < 5.0
        assert p.returncode == 128 + sig, err
        assert err.strip().splitlines()[-1] == (f"hycosim sweep: interrupted by {sig.name}: 1 "
                                                f"runs left; run it again with --resume")
        assert len(workers) == 2 and not [w for w in workers if b"spawn_main" in _cmdline(w)]
        assert json.loads((out / "sweep.json").read_text())["interrupted"]


# ---------------------------------------------------------------------------- the row store

def test_a_short_write_is_completed_and_a_full_disk_stops_the_sweep(tmp_path, monkeypatch,
                                                                    capsys):
    from hycosim.studies.sweep import execute, store

    spec = _spec(tmp_path, "", "[1, 2, 3, 4]")
    real, calls = os.write, []

    def disk(fd, data):
        calls.append(len(data))
        if len(calls) == 1:
            return real(fd, data[:7])  # a short write: the rest must follow
        if len(calls) >= 4:  # the third row: the disk is full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd, data)

    monkeypatch.setattr(store.os, "write", disk)
    monkeypatch.setattr(execute, "local_pool", lambda tasks, n, **kw: serial_pool(tasks))
    out = tmp_path / "o"
    assert main(["sweep", str(spec), "--out", str(out), "--batch", "1", "--no-figures"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (  # after the progress line, one line
        f"hycosim sweep: error: writing a row to '{out / 'runs.jsonl'}' failed (No space left "
        f"on device); the sweep stopped with 2 rows stored, each whole: free space and run it "
        f"again with --resume.")
    rows = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    assert [r["seed"] for r in rows] == [1, 2]  # whole rows, the first one written in two
    monkeypatch.setattr(store.os, "write", real)
    assert main(["sweep", str(spec), "--out", str(out), "--resume", "--no-figures"]) == 0
    assert [json.loads(x)["seed"] for x in (out / "runs.jsonl").read_text().splitlines()] \
        == [1, 2, 3, 4]


@pytest.mark.parametrize("bad, why", [
    (b'{"key": "x", "case": 0, "seed": 2, "st\xffatus": "ok"}\n', "not JSON"),
    (b'{"case": 0, "seed": 2, "status": "ok"}\n', "no `key`"),
    (b'[1, 2]\n', "not a JSON object"),
])
def test_a_damaged_middle_line_is_one_error_and_loses_no_row(tmp_path, capsys, bad, why):
    spec, out = _spec(tmp_path, "", "[1, 2, 3]"), tmp_path / "o"
    sweep.run_sweep(spec, out, executor=serial_pool, figures=False, progress=False)
    lines = (out / "runs.jsonl").read_bytes().splitlines(keepends=True)
    # seed 2's row damaged, a blank line before it (a blank line is no row, and no error)
    (out / "runs.jsonl").write_bytes(lines[0] + b"\n" + bad + lines[2])
    before = (out / "runs.jsonl").read_bytes()
    assert main(["sweep", str(spec), "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        f"hycosim sweep: error: `--out` '{out}': runs.jsonl line 3 of 4 is not a whole row "
        f"({why}")
    assert (out / "runs.jsonl").read_bytes() == before  # nothing dropped, nothing re-run
    # the line deleted by hand: its run alone is run again, the row after it is kept
    (out / "runs.jsonl").write_bytes(before.replace(bad, b""))
    res = sweep.run_sweep(spec, out, resume=True, executor=serial_pool, figures=False,
                          progress=False)
    stored = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines() if x]
    assert res.complete and [r["seed"] for r in stored] == [1, 3, 2]
    assert stored[1] == json.loads(lines[2])


def test_hand_edited_row_store_line_without_its_key_is_one_line(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "runs.jsonl").write_text('{"case": 0, "seed": 1, "status": "ok"}\n')
    spec = _spec(tmp_path, "")
    assert main(["sweep", str(spec), "--out", str(out), "--resume"]) == 2
    assert capsys.readouterr().err.splitlines()[0] == (
        f"hycosim sweep: error: `--out` '{out}': runs.jsonl line 1 of 1 is not a whole row "
        f"(no `key`); nothing was dropped: mend or delete that line (the run of a deleted row "
        f"is run again by --resume).")


# ---------------------------------------------------------------------------- output folders

def test_sweep_out_follows_the_output_folder_rules(tmp_path, capsys):
    study = tmp_path / "study"
    study.mkdir()
    (study / "REPORT.md").write_text("the study's report")
    (study / "notes.txt").write_text("mine")
    spec = _spec(tmp_path, "")
    assert main(["sweep", str(spec), "--out", str(study), "--no-figures"]) == 2
    assert capsys.readouterr().err.splitlines()[0] == (
        f"hycosim sweep: error: `--out` '{study}' holds the results of an earlier run "
        f"(REPORT.md); pass --force to replace them, or choose another folder.")
    assert (study / "REPORT.md").read_text() == "the study's report"
    assert not (study / "runs.jsonl").exists()
    assert main(["sweep", str(spec), "--out", str(study), "--no-figures", "--force"]) == 0
    assert (study / "REPORT.md").read_text().startswith("# Sweep `spec`")
    assert (study / "notes.txt").read_text() == "mine"  # not hycosim's: left alone
    # a sweep's own folder: --resume finishes it, --force starts it anew
    assert main(["sweep", str(spec), "--out", str(study), "--no-figures"]) == 2
    assert "--resume to finish it, --force to start it anew" in capsys.readouterr().err
    assert main(["sweep", str(spec), "--out", str(study), "--no-figures", "--force"]) == 0
    assert line_count(study / "runs.jsonl") == 1
    # a run's folder (its manifest) is refused as well
    run = tmp_path / "run"
    assert main(["run", "paper-nominal", "--duration", "0.1", "--no-figures", "--out",
                 str(run)]) == 0
    assert main(["sweep", str(spec), "--out", str(run)]) == 2
    assert "holds the results of an earlier run" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["../..", "/tmp/x", "a/b", "..", ".hidden", "c:x", ""])
def test_a_spec_name_cannot_lead_out_of_the_sweeps_folder(tmp_path, name):
    with pytest.raises(ParameterError, match=r"spec key `name` must be a plain folder name"):
        sweep.load_spec({"base": "paper-noise", "name": name})


# ---------------------------------------------------------------------------- changed files

def test_resume_reruns_the_runs_whose_fmu_changed(crasher, tmp_path):
    fmu = tmp_path / "plant.fmu"
    fmu.write_bytes(crasher.read_bytes())
    body = (f'[[cases]]\n"plant.kind" = "python"\n[[cases]]\n"plant.kind" = "fmu"\n'
            f'"plant.fmu" = "{fmu}"\n"plant.fmu_check" = false\n')
    spec, out = _spec(tmp_path, body, "[1, 2]"), tmp_path / "o"
    first = sweep.run_sweep(spec, out, executor=serial_pool, figures=False, progress=False)
    assert first.complete and all(r["status"] == "ok" for r in first.rows)
    fmu.write_bytes(crasher.read_bytes() + b"\0")  # another file at the same path
    again = sweep.run_sweep(spec, out, resume=True, executor=serial_pool, figures=False,
                            progress=False)
    stored = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    assert [(r["case"], r["seed"]) for r in stored[4:]] == [(1, 1), (1, 2)]  # the FMU's only
    assert {r["key"] for r in again.rows} == {r["key"] for r in stored[:2] + stored[4:]}


# ---------------------------------------------------------------------------- bad specs

@pytest.mark.parametrize("data, first", [
    ('name = "caf\xe9"\nbase = "paper-noise"\n'.encode("latin-1"),
     "is not UTF-8 text (TOML must be): byte 11 is 0xe9."),
    (bytes(range(256)), "is not UTF-8 text (TOML must be): byte 128 is 0x80."),
    (b'base = "paper-noise"\n\x00\x01\x02', "is not valid TOML: "),
    (b'base = "paper-noise"\n[set]\nfault = [1, 2]\n',
     "case 0 (the base case): sweep key `fault` must be a list of fault tables ({agent, rotor, "
     "eta, ...}); got [1, 2]."),
    (b'base = "paper-noise"\nseeds = [18446744073709551616]\n',
     "spec key `seeds` must be ints in [0, 2**63 - 1]; got 18446744073709551616."),
    (b'base = "paper-noise"\nseeds = [-1]\n', "spec key `seeds` must be ints in [0, 2**63"),
    (b'base = "paper-noise"\ntimeout = 0\n', "spec key `timeout` (s of wall-clock time a run "
     "may take) must be a number > 0; got 0."),
    (b'base = "paper-noise"\nname = "../.."\n', "spec key `name` must be a plain folder name"),
])
def test_bad_specs_are_one_line_and_exit_2(tmp_path, capsys, data, first):
    spec = tmp_path / "bad.toml"
    spec.write_bytes(data)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("hycosim sweep: error: ") and first in err[0]
    assert not (tmp_path / "o").exists()


def test_auto_batches_are_about_four_per_worker():
    from hycosim.studies.sweep.execute import auto_batch

    assert [auto_batch(n, 2) for n in (1, 8, 9, 20, 1000, 10**6)] == [1, 1, 2, 3, 50, 50]


# ---------------------------------------------------------------------------- dask

@pytest.mark.parametrize("address, first", [
    ("not a url", "`--dask` must be 'local' or a scheduler address tcp://HOST:PORT"),
    ("http://127.0.0.1:8786", "`--dask` scheme must be tcp:// or tls://"),
    ("ucx://127.0.0.1:8786", "`--dask` scheme must be tcp:// or tls://"),
    ("tls://127.0.0.1:8786", "a tls:// scheduler needs Dask's TLS settings"),
    ("tcp://127.0.0.1:99999", "`--dask` port must be in [1, 65535]; got 99999"),
    ("tcp://:8786", "`--dask` must be 'local' or a scheduler address"),
])
def test_bad_dask_addresses_are_one_line(tmp_path, capsys, address, first):
    pytest.importorskip("dask.distributed")
    assert main(["sweep", str(_spec(tmp_path, "")), "--dask", address,
                 "--out", str(tmp_path / "o")]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("hycosim sweep: error: ") and first in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("reply", [b"HTTP/1.1 400 Bad Request\r\n\r\n", None])
def test_a_port_that_is_not_a_dask_scheduler_is_one_line(tmp_path, capsys, monkeypatch,
                                                         reply):
    """A TCP server on the loopback that answers like a web server, or not at all."""
    import socket
    import threading

    pytest.importorskip("dask.distributed")
    from hycosim.studies.sweep import execute

    monkeypatch.setattr(execute, "DASK_CONNECT_TIMEOUT_S", 2.0)
    server = socket.create_server(("127.0.0.1", 0))
    held, done = [], threading.Event()

    def serve():
        server.settimeout(0.2)
        while not done.is_set():
            try:
                conn, _ = server.accept()
            except OSError:
                continue
            held.append(conn)
            if reply is not None:
                conn.sendall(reply)
                conn.close()

    threading.Thread(target=serve, daemon=True).start()
    address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
    t0 = time.monotonic()
    try:
        rc = main(["sweep", str(_spec(tmp_path, "")), "--dask", address, "--out",
                   str(tmp_path / "o")])
    finally:
        done.set()
        server.close()
        for c in held:
            c.close()
    assert rc == 2 and time.monotonic() - t0 < 30
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith(f"hycosim sweep: error: `--dask` {address!r}") or \
        line.startswith(f"hycosim sweep: error: `--dask` could not connect to the scheduler "
                        f"at {address!r}")
    assert ("no Dask scheduler answered within 2 s" in line) == (reply is None)


def test_kill_9_of_a_sweep_leaves_no_process_behind_within_10_s(crasher, tmp_path):
    """Two workers hung in an FMU's doStep, and the resource tracker, when the sweep is
    killed with SIGKILL (nothing of it runs to clean up): all gone within 10 s."""
    spec = _spec(tmp_path, _fmu_case(crasher, 3), "[1, 2]")
    p = _sweep(spec, "--out", tmp_path / "o", "--workers", "2", "--batch", "1", "--no-figures")
    hung = lambda: [w for w in _workers(p.pid) if b"crasher" in _maps(w)]  # noqa: E731
    wait_until(lambda: len(hung()) == 2 or p.poll() is not None, 120, "two workers in the FMU")
    assert p.poll() is None, p.communicate()
    assert len(session_processes(p.pid)) >= 3  # the sweep, its workers, the resource tracker
    p.kill()
    p.communicate(timeout=30)
    t0 = time.monotonic()
    wait_until(lambda: not session_processes(p.pid), 10, "no process of the sweep's session left")
    assert time.monotonic() - t0 < 10


_GATE = None  # the Event that holds the runs a test's scheduler cancels


def _held(batch: list[dict]) -> list[dict]:
    _GATE.wait(60)
    return sweep.run_batch(batch)


def test_runs_a_dask_scheduler_cancelled_are_not_failed_and_resume_runs_them(tmp_path):
    """The first batch finishes, the scheduler cancels the other two (as a lost scheduler
    does: ``scheduler-connection-lost``): one row stored, none failed, the sweep
    interrupted; ``--resume`` (without ``--retry-failed``) runs the two."""
    global _GATE
    import threading

    dd = pytest.importorskip("dask.distributed")
    from hycosim.studies.sweep.execute import dask_rows

    spec, out = _spec(tmp_path, "", "[1, 2, 3]"), tmp_path / "o"
    _GATE = threading.Event()

    @contextlib.contextmanager
    def cut(batches):
        with dd.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                             dashboard_address=None) as cluster, dd.Client(cluster) as client:
            first = client.submit(sweep.run_batch, batches[0], pure=False)
            first.result()
            rest = client.map(_held, batches[1:], pure=False)
            client.cancel(rest)
            try:
                yield dask_rows([first, *rest], batches)
            finally:
                _GATE.set()

    res = sweep.run_sweep(spec, out, executor=cut, batch=1, figures=False, progress=False)
    assert res.interrupted and res.signal is None and res.done == 1
    assert res.lost.startswith("the Dask scheduler cancelled 2 runs before they finished")
    assert [r["status"] for r in res.rows] == ["ok"] and line_count(out / "runs.jsonl") == 1
    assert json.loads((out / "sweep.json").read_text())["lost"] == res.lost
    again = sweep.run_sweep(spec, out, resume=True, executor=serial_pool, figures=False,
                            progress=False)
    assert [r["status"] for r in again.rows] == ["ok"] * 3 and again.complete
    assert line_count(out / "runs.jsonl") == 3
