"""Helpers the test files share (fixtures go in the nearest ``conftest.py``)."""

from __future__ import annotations

import contextlib
import threading
import time
from pathlib import Path

#: The checkout's root: the tests run commands and read files from it.
ROOT = Path(__file__).resolve().parents[1]


def wait_until(condition, timeout_s: float, what: str = "the condition") -> None:
    """Wait for ``condition()`` to hold, checking every 20 ms; fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"{what} did not hold within {timeout_s} s"
        threading.Event().wait(0.02)


def line_count(path: Path) -> int:
    """The number of lines in ``path``, 0 if it is not a file."""
    return path.read_bytes().count(b"\n") if path.is_file() else 0


def serial_pool(batches):
    """An in-process executor for sweeps: the same rows as a pool, without process start-up."""
    from hycosim.studies import sweep

    return contextlib.nullcontext(map(sweep.run_batch, batches))


def session_processes(sid: int) -> list[int]:
    """The live processes of session ``sid`` (Linux /proc; zombies left out)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[3]) == sid and fields[0] != "Z":  # state, ppid, pgrp, session
            found.append(int(stat.parent.name))
    return found
