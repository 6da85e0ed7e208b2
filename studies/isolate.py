"""Runs in a process of their own: an FMU that crashes, exits or hangs costs that process only.

An FMU is native code loaded into the process that steps it: a segfault, an
``abort()``, an ``exit(3)`` or a ``doStep`` that never returns takes hycosim with
it (an ``exit(3)`` would even read as hycosim's own "lost control"). With
``hycosim run --isolate`` the simulation runs in a child process (the ``spawn``
start method) and the command stays in the parent, which waits on the child's
pipe and its death together:

- the child's death (a signal, an exit code) becomes a ``failed`` summary and one
  line naming it and the FMU, exit 1;
- past the run's wall-clock limit (``--timeout``) the child is killed: ``failed``,
  one line, exit 1;
- SIGINT or SIGTERM reaches the child, which stops at the next step boundary and
  sends its partial trace; a child stuck in a call (a hung ``doStep``) sends the
  trace to its last completed step from its signal-watching thread
  (:class:`studies.simulation.StopOnSignals`) and ends; one that sends nothing within
  :data:`GRACE_S` is killed and the run ends ``interrupted`` without a trace.

The cost is the child's start (an interpreter and hycosim's imports, about a
second) and one copy of the trace through the pipe; a step costs what it costs
in-process (the benchmark ``studies/benchmarks/isolate.py`` measures both).

:func:`check_binary` refuses, before anything loads it, a shared library that is
shorter than its own headers say (a truncated FMU binary would otherwise end the
process with SIGBUS when it is mapped).
"""

from __future__ import annotations

import contextlib
import os
import signal
import struct
import sys
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hycosim.automaton.exceptions import HycosimError, ParameterError

__all__ = ["GRACE_S", "IsolatedRunDied", "add_isolate_options", "answer", "check_binary",
           "check_fmu", "check_isolate_options", "describe_exit",
           "run_isolated", "watch_parent"]

#: Seconds an isolated run has, after a signal, to stop at a step boundary and send its
#: partial trace before it is killed.
GRACE_S = 3.0


def describe_exit(exitcode: int | None) -> str:
    """A process's end in words: ``"died of SIGSEGV (Segmentation fault)"``,
    ``"exited with code 3"``."""
    if exitcode is None:
        return "died"
    if exitcode < 0:
        try:
            sig = signal.Signals(-exitcode)
        except ValueError:
            return f"died of signal {-exitcode}"
        return f"died of {sig.name} ({signal.strsignal(sig) or sig.name})"
    return f"exited with code {exitcode}"


def add_isolate_options(p) -> None:
    """The options ``--isolate`` and ``--timeout`` of a command that runs a simulation."""
    p.add_argument("--isolate", action="store_true",
                   help="simulate in a child process: an FMU that crashes, exits or hangs "
                        "fails the run with one line instead of taking hycosim with it")
    p.add_argument("--timeout", type=float, metavar="SECONDS",
                   help="with --isolate: wall-clock limit of the simulation (then killed)")


def check_isolate_options(args) -> None:
    """Refuse a ``--timeout`` that is not a positive number of seconds, or comes without
    ``--isolate`` (only a child process can be stopped at its limit)."""
    if args.timeout is not None and (not args.isolate or not 0 < args.timeout < float("inf")):
        raise ParameterError(f"`--timeout` must be a number of seconds > 0, with --isolate; "
                             f"got {args.timeout}{'' if args.isolate else ' without --isolate'}.")


def watch_parent(parent: int, interval: float = 0.5) -> None:
    """End this process (``os._exit(1)``) as soon as the process ``parent`` ends.

    For a worker or an isolated run's child, so that none outlives the command that
    started it, whatever the parent died of (``kill -9`` included) and whatever the
    worker is doing (a hung FMU call included): a daemon thread waits on the parent, on
    a pidfd where the system has them (Linux 5.3), else by checking ``os.getppid()``
    every ``interval`` s. On Linux the kernel is also asked to kill this process when
    the parent dies (``PR_SET_PDEATHSIG``), which alone is not enough: it fires when
    the parent's *thread* that started the child ends, not the process, and Linux only.
    Call it first thing in the child.
    """
    import threading

    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before we looked
        os._exit(1)
    fd = None
    if hasattr(os, "pidfd_open"):
        try:
            fd = os.pidfd_open(parent)
        except ProcessLookupError:
            os._exit(1)
        except OSError:  # an older kernel
            fd = None

    def watch() -> None:
        with contextlib.suppress(AttributeError, ValueError, OSError):  # not for signals
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        if fd is not None:
            import select

            select.select([fd], [], [])  # readable when the parent has ended
        else:
            stop = threading.Event()
            while os.getppid() == parent:
                stop.wait(interval)
        os._exit(1)

    threading.Thread(target=watch, name="hycosim-parent-watch", daemon=True).start()


class IsolatedRunDied(HycosimError, RuntimeError):
    """The child process of an isolated run died, or was killed at its time limit."""


#: The pipe to the parent, in an isolated run's child (for :func:`answer`).
_conn = None


def answer(result: Any) -> None:
    """In an isolated run's child: send ``result`` to the parent now, as if the child's
    function had returned it (for a thread that ends a run whose main thread is stuck in
    a call, then the process)."""
    if _conn is not None:
        with contextlib.suppress(BrokenPipeError, OSError):
            _conn.send(result)


def _child(conn, parent: int, fn: Callable, args: tuple, tmp: str | None = None) -> None:
    global _conn
    watch_parent(parent)
    if tmp is not None:  # what it extracts (FMUs) goes where the parent removes it
        import tempfile

        os.environ["TMPDIR"] = tempfile.tempdir = tmp
    _conn = conn
    try:
        result = fn(*args)
    except BaseException as exc:  # noqa: BLE001 - sent to the parent, which raises it
        result = _Raised(exc)
    with contextlib.suppress(BrokenPipeError, OSError):
        conn.send(result)


class _Raised:
    def __init__(self, exc: BaseException):
        try:
            import pickle

            pickle.dumps(exc)
            self.exc: BaseException = exc
        except Exception:  # noqa: BLE001 - an exception that does not pickle: its text
            self.exc = HycosimError(f"{type(exc).__name__}: {exc}")


def run_isolated(fn: Callable, *args: Any, timeout: float | None = None,
                 what: str = "the run") -> Any:
    """``fn(*args)`` in a child process; its return value (or its exception, raised here).

    Parameters
    ----------
    fn : callable
        A module-level function (the child imports it by name); it handles SIGINT and
        SIGTERM itself (e.g. stops at a step boundary and returns what it has).
    timeout : float, optional
        Wall-clock limit, s: past it the child is killed.
    what : str
        What the child does, for messages.

    Raises
    ------
    IsolatedRunDied
        The child died (its signal or exit code in the message) or was killed at
        ``timeout``.
    KeyboardInterrupt
        A signal here, and the child did not answer within :data:`GRACE_S` (killed) or
        ended without answering.
    """
    import multiprocessing as mp  # (here: a run that is not isolated does not load it)
    import shutil
    import tempfile
    from multiprocessing.connection import wait

    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    # the child's temporary files (each FMU it loads is unpacked there) in a folder this
    # process removes however the child ends: a child that dies cleans up nothing
    tmp = tempfile.mkdtemp(prefix="hycosim-isolated-")
    proc = ctx.Process(target=_child, args=(child, os.getpid(), fn, args, tmp), daemon=True)
    try:
        proc.start()
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    child.close()
    deadline = time.monotonic() + timeout if timeout else None
    signalled = False
    try:
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                ready = wait([parent, proc.sentinel], left)
            except KeyboardInterrupt:  # the signal reached us: the child stops, or is killed
                signalled = True
                ready = _after_signal(proc, parent)
                if not ready:
                    raise
            if parent in ready:
                try:
                    result = parent.recv()
                except (EOFError, OSError):  # died as it answered
                    proc.join(GRACE_S)
                    if signalled:  # it ended on the signal passed on: interrupted
                        raise KeyboardInterrupt from None
                    raise IsolatedRunDied(f"the process of {what} "
                                          f"{describe_exit(proc.exitcode)}") from None
                if isinstance(result, _Raised):
                    raise result.exc
                return result
            if proc.sentinel in ready:
                proc.join(GRACE_S)
                if signalled:
                    raise KeyboardInterrupt
                raise IsolatedRunDied(f"the process of {what} {describe_exit(proc.exitcode)}")
            if deadline is not None and time.monotonic() >= deadline:
                raise IsolatedRunDied(f"{what} exceeded its wall-clock limit of {timeout:g} s "
                                      f"and was killed")
    finally:
        parent.close()
        if proc.is_alive():
            proc.kill()
        proc.join(GRACE_S)
        shutil.rmtree(tmp, ignore_errors=True)


def _after_signal(proc, conn) -> list:
    """Pass SIGINT on to the child (a SIGTERM to us alone, or a Ctrl-C to the group, alike),
    then give it :data:`GRACE_S` to answer; the ready list, empty if it did not."""
    from multiprocessing.connection import wait

    with contextlib.suppress(OSError):
        if proc.pid is not None:
            os.kill(proc.pid, signal.SIGINT)
    end = time.monotonic() + GRACE_S
    while time.monotonic() < end:
        try:
            return wait([conn, proc.sentinel], max(0.0, end - time.monotonic()))
        except KeyboardInterrupt:  # a second signal: keep the same deadline
            continue
    return []


# ---------------------------------------------------------------------------- binaries

def _elf_end(data: bytes) -> int:
    """The file length an ELF file's headers need (section and program headers, the
    segments they describe)."""
    bits64, little = data[4] == 2, data[5] == 1
    e = "<" if little else ">"
    if bits64:
        phoff, shoff = struct.unpack_from(e + "QQ", data, 0x20)
        phentsize, phnum, shentsize, shnum = struct.unpack_from(e + "HHHH", data, 0x36)
    else:
        phoff, shoff = struct.unpack_from(e + "II", data, 0x1C)
        phentsize, phnum, shentsize, shnum = struct.unpack_from(e + "HHHH", data, 0x2A)
    need = max(phoff + phentsize * phnum, shoff + shentsize * shnum)
    for i in range(phnum):
        at = phoff + i * phentsize
        if at + phentsize > len(data):
            break
        if bits64:
            _, _, off, _, _, filesz = struct.unpack_from(e + "IIQQQQ", data, at)
        else:
            _, off, _, _, filesz = struct.unpack_from(e + "IIIII", data, at)
        need = max(need, off + filesz)
    return need


def check_binary(data: bytes, name: str) -> None:
    """Refuse a shared library shorter than its own headers say (ELF; other formats and
    anything unreadable as ELF are left to the loader, which reports them)."""
    if data[:4] != b"\x7fELF":
        return
    try:
        need = _elf_end(data)
    except struct.error:
        need = len(data) + 1  # the headers themselves are cut
    if need > len(data):
        raise ParameterError(f"{name} is truncated: {len(data)} bytes, its ELF headers need "
                             f"{need}; rebuild or copy it again.")


def check_fmu(path: str | Path, option: str = "plant.fmu") -> None:
    """Check each binary of the FMU at ``path`` for this platform with :func:`check_binary`
    (``ParameterError`` naming the FMU and the entry)."""
    here = {"linux": "linux", "darwin": "darwin", "win32": "win"}.get(sys.platform, "?")
    try:
        with zipfile.ZipFile(path) as z:
            for info in z.infolist():
                # this platform's binaries; a huge entry is the archive checks' to refuse
                if info.filename.startswith("binaries/") and here in info.filename.lower() \
                        and info.filename.endswith((".so", ".dylib", ".dll")) \
                        and info.file_size < 2**29:
                    check_binary(z.read(info), f"`{option}` {str(path)!r}: its binary "
                                               f"{info.filename!r}")
    except (OSError, zipfile.BadZipFile):
        return  # not readable as an archive: the FMU loader says so in its own words
