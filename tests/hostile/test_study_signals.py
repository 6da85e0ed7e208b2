"""``hycosim study paper`` under signals: SIGTERM / SIGINT stop it within 5 s at its runs'
boundaries with every finished run kept, ``--resume`` finishes it to the rows of an
uninterrupted study, an interrupted ``--force`` keeps the earlier study, and ``kill -9``
leaves no process behind (issue 35)."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.e2e.quick_study import quick_study
from tests.helpers import session_processes as _session
from tests.helpers import wait_until

ROOT = Path(__file__).resolve().parents[2]
linux = pytest.mark.skipif(not sys.platform.startswith("linux"),
                           reason="reads the processes from Linux /proc")
#: The quick study of the claims' tests (8 s, --quick, its --set), on the command line.
OPTIONS = ["--quick", "--duration", "8", "--set", "reference.altitude=2.5", "--workers", "2"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    # the claims' quick study: one study per test session for both files
    return quick_study(str(tmp_path_factory.getbasetemp()))[0]


def _study(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hycosim.studies.cli", "study", "paper",
                             *args], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _table(path: Path) -> list[dict]:
    """A study's per-run table as text, less the one column that is a measured time."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r.pop("cpu_us_per_agent_step")
    return rows


def _stores(work: Path) -> dict[str, list[bytes]]:
    """The rows of each frontier sweep's row store (the regimes' sweeps run at once, so
    each store grows on its own)."""
    return {s.parent.name: s.read_bytes().splitlines()
            for s in sorted(work.glob("sweeps/*/runs.jsonl"))}


def _kept(work: Path) -> tuple[dict[str, int], list[bytes]]:
    """What an interrupted study kept: each recorded detail run's trace (its mtime) and
    the rows of every frontier sweep's row store."""
    details = {p.stem: (work / "runs" / p.stem / "trace.npz").stat().st_mtime_ns
               for p in (work / ".book" / "details").glob("[!.]*.json")}  # (not a write)
    return details, [line for rows in _stores(work).values() for line in rows]


def _under_way(work: Path) -> bool:
    """Detail runs and frontier runs finished: an interruption now has something to keep
    and something to drop."""
    try:
        details, rows = _kept(work)
    except OSError:
        return False
    return len(details) >= 2 and len(rows) >= 10


def _interrupt(p: subprocess.Popen, sig: int, work: Path) -> tuple[float, str]:
    wait_until(lambda: p.poll() is not None or _under_way(work), 600, "the study under way")
    assert p.poll() is None, p.communicate()
    t0 = time.monotonic()
    p.send_signal(sig)
    err = p.communicate(timeout=120)[1]
    return time.monotonic() - t0, err


def _said(err: str) -> str:
    """The study's last line of its own on stderr (it ended on its own, not by the
    watching thread's last resort for a run that does not return)."""
    line = [x for x in err.splitlines() if x.startswith("hycosim study:")][-1]
    assert "did not return" not in line, err
    return line


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and ".study-resume" not in p.parts and p.name != ".hycosim.lock"
            and not p.name.endswith(".lock")}


@linux
def test_a_signal_stops_the_study_within_5_s_and_resume_gives_the_uninterrupted_rows(
        uninterrupted, tmp_path):
    """The uninterrupted study copied into OUT; ``--force`` into OUT stopped by SIGTERM
    with runs finished (the earlier study kept byte for byte); ``--resume`` stopped by
    SIGINT (what it kept not run again); ``--resume`` to the end: the rows, events and
    claims of the uninterrupted study, and the earlier study replaced only then."""
    out = tmp_path / "study"
    shutil.copytree(uninterrupted, out)
    before = _files(out)
    work = out / ".study-resume"
    took, err = _interrupt(_study(*OPTIONS, "--out", str(out), "--force"), signal.SIGTERM,
                           work)
    last = _said(err)
    assert took < 5.0, err
    assert last.startswith("hycosim study: interrupted by SIGTERM; ") and last.endswith(
        f"are kept in {work}: `hycosim study paper --out {out} --resume` finishes the study "
        f"(the earlier study in {out} is kept until then)"), err
    assert _files(out) == before  # the earlier study, untouched
    first, rows = _kept(work)
    assert first and rows
    stores = _stores(work)

    p = _study("--out", str(out), "--resume", "--workers", "2")
    wait_until(lambda: p.poll() is not None or len(_kept(work)[1]) > len(rows) + 10, 600,
               "the resumed study under way")
    took, err = _interrupt(p, signal.SIGINT, work)
    assert took < 5.0, err
    assert _said(err).startswith("hycosim study: interrupted by SIGINT; ") and \
        "study paper: resuming, " in err, err
    assert _files(out) == before
    details, more = _kept(work)
    assert {k: details[k] for k in first} == first  # the kept detail runs were not rerun
    # nor the kept frontier runs: each store's rows are where they were, the new after them
    grown = _stores(work)
    assert all(grown[k][:len(v)] == v for k, v in stores.items()) and len(more) > len(rows)

    p = _study("--out", str(out), "--resume", "--workers", "2")
    _, err = p.communicate(timeout=900)
    assert p.returncode == 0, err
    assert not work.exists()
    assert _table(out / "runs.csv") == _table(uninterrupted / "runs.csv")
    for name in ("events.csv", "claims.json", "frontiers.json", "switching.json"):
        assert (out / name).read_bytes() == (uninterrupted / name).read_bytes(), name
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["resumed"] is True and prov["quick"] is True and prov["duration"] == 8.0


@linux
def test_kill_9_of_the_study_leaves_no_process_behind_within_10_s(tmp_path, capsys):
    """Killed while its sweep workers, the fault envelope's pool and the side process
    run: none of them (nor the resource tracker) outlives it by 10 s; the folder then
    holds the interrupted study, which a study without --resume or --force refuses."""
    from hycosim.studies.cli import main

    out = tmp_path / "study"
    p = _study(*OPTIONS, "--out", str(out))
    # the study, 2 sweep workers, 2 + 1 side processes (and the resource tracker)
    wait_until(lambda: p.poll() is not None or len(_session(p.pid)) >= 6, 300,
               "the study's worker processes")
    assert p.poll() is None, p.communicate()
    p.kill()
    p.communicate(timeout=30)
    t0 = time.monotonic()
    wait_until(lambda: not _session(p.pid), 10, "no process of the study's session left")
    assert time.monotonic() - t0 < 10
    assert (out / ".study-resume" / ".book" / "study.json").is_file()
    assert main(["study", "paper", *OPTIONS, "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and re.fullmatch(
        rf"hycosim study: error: `--out` {re.escape(repr(str(out)))} holds an interrupted "
        rf"study \(\d+ runs and \d+ fault envelope runs finished in \.study-resume\); pass "
        rf"--resume to finish it, or --force to start anew\.", err[0]), err
