"""The local worker pool of a sweep: worker processes whose death or hang fails their runs only.

``multiprocessing.Pool`` waits forever for the result of a worker that died (a
segfault in an FMU, the OOM killer, ``kill -9``), and its ``terminate`` can
hang behind it. Here the parent gives each worker one batch at a time over a
pipe and waits on the pipes and the processes' sentinels together, so it sees
at once a worker that died; it also kills a worker whose batch outlives the
per-run wall-clock limit. Either way the batch's runs become ``failed`` rows
that name the signal (or exit code) and the FMUs the runs read, a fresh
worker takes the next batch, and the sweep goes on. On any exit (Ctrl-C and
SIGTERM included) the workers are terminated, then killed if they do not go
within a second: no worker outlives the sweep, whatever it is doing.

A :class:`StopRequest` given to the pool (the study's, whose sweeps run in a thread the
signals do not reach) stops it the same way as soon as it is set, from any thread or a
signal handler: the parent waits on it beside the pipes.

A worker also ends as soon as its parent does (:func:`studies.isolate.watch_parent`:
a thread waiting on the parent, and ``PR_SET_PDEATHSIG`` on Linux), so a ``kill -9``
of the sweep leaves no orphan still running its batch, even one stuck in an FMU call.
The pool uses the ``spawn`` start method on every system.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import select
import signal
import socket
import time
from collections.abc import Callable, Iterator
from multiprocessing.connection import wait
from typing import Any

from ..isolate import describe_exit, watch_parent

__all__ = ["StopRequest", "failed_rows", "local_pool"]

#: Seconds a worker has to go after SIGTERM before it is killed.
_GRACE_S = 1.0


class StopRequest:
    """A request that long work stop at its next run boundary, made from any thread or a
    signal handler and seen by waits on other threads at once.

    :meth:`set` only assigns an attribute and writes one byte to a socket pair, so a
    Python signal handler may call it whatever the interrupted code holds (a
    ``threading.Event`` there could deadlock on its own lock); a wait (:meth:`wait`, or
    :func:`multiprocessing.connection.wait` on this object, which has a ``fileno``)
    returns as soon as it is set.
    """

    def __init__(self) -> None:
        self._r, self._w = socket.socketpair()
        self._r.setblocking(False)
        self._w.setblocking(False)
        self._set = False
        #: The signal that asked for the stop (its number), if one did.
        self.signum: int | None = None

    def set(self, signum: int | None = None) -> None:
        """Ask for the stop (``signum``: the signal that asks; the first one is kept)."""
        if signum is not None and self.signum is None:
            self.signum = signum
        self._set = True
        with contextlib.suppress(OSError):  # full (already set) or closed: no matter
            self._w.send(b"\0")

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float | None = None) -> bool:
        """Wait up to ``timeout`` s (None: for ever) for the stop; whether it was asked."""
        if not self._set:
            with contextlib.suppress(OSError, ValueError):
                select.select([self._r], [], [], timeout)
        return self._set

    def fileno(self) -> int:
        return self._r.fileno()

    def close(self) -> None:
        self._r.close()
        self._w.close()


def failed_rows(batch: list[dict], error: str) -> list[dict]:
    """The rows of a batch whose runs did not return: status ``failed`` and ``error``."""
    return [{"key": t["key"], "case": t["case"], "seed": t["seed"], **t["values"],
             "status": "failed", "error": error} for t in batch]


def worker_init() -> None:
    """Pool worker: ignore Ctrl-C (the parent stops the pool) and import once."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from .. import (
        builder,  # noqa: F401 - the heavy imports, once per worker
        simulation,  # noqa: F401
    )


@contextlib.contextmanager
def single_threaded_blas():
    """Each worker is one process per core: keep BLAS from starting threads of its own."""
    names = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    old = {k: os.environ.get(k) for k in names}
    os.environ.update({k: "1" for k in names})
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _files(batch: list[dict]) -> str:
    files = sorted({f for t in batch for f in t.get("files", {})})
    return f" (files read: {', '.join(files)})" if files else ""


def _worker_main(conn, parent: int, run: Callable[[list[dict]], list[dict]]) -> None:
    """A worker: ``run`` each batch received, send its rows back; end when the pipe
    closes."""
    watch_parent(parent)
    worker_init()
    try:
        conn.send(None)  # ready: the imports are done, the clock of a batch may start
    except (BrokenPipeError, OSError):
        return
    while True:
        try:
            batch = conn.recv()
        except (EOFError, OSError):
            return
        try:
            conn.send(run(batch))
        except (BrokenPipeError, OSError):
            return


class _Worker:
    def __init__(self, ctx, run: Callable[[list[dict]], list[dict]]):
        self.run = run
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, os.getpid(), run),
                                daemon=True)
        with single_threaded_blas():
            self.proc.start()
        child.close()
        self.ready = False
        self.batch: list[dict] | None = None
        self.deadline = math.inf

    def give(self, batch: list[dict], limit_s: float | None) -> None:
        self.batch = batch
        self.deadline = time.monotonic() + limit_s * len(batch) if limit_s else math.inf
        self.conn.send(batch)

    def stop(self) -> None:
        self.conn.close()
        if self.proc.is_alive():
            self.proc.terminate()
        self.proc.join(_GRACE_S)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(_GRACE_S)


def _supervise(batches: list[list[dict]], limit_s: float | None,
               pool: list[_Worker], ctx, stop: StopRequest | None = None
               ) -> Iterator[list[dict]]:
    from hycosim.automaton.exceptions import HycosimError

    pending = list(reversed(batches))
    dead_at_start = 0
    while pending or any(w.batch is not None for w in pool):
        if stop is not None and stop.is_set():
            # as Ctrl-C (after the rows already in: they are finished runs); the pool stops
            raise KeyboardInterrupt
        for w in pool:
            if w.ready and w.batch is None and pending:
                try:
                    w.give(pending[-1], limit_s)
                except OSError:  # the worker died idle: the batch goes to its successor
                    w.batch = None
                    pool[pool.index(w)] = _replace(w, ctx)
                    continue
                pending.pop()
        # the busy workers, and those still starting while batches wait
        watched = [w for w in pool if w.batch is not None or (pending and not w.ready)]
        soonest = min((w.deadline for w in watched if w.batch is not None), default=math.inf)
        timeout = None if soonest == math.inf else max(0.0, soonest - time.monotonic())
        ready = set(wait([x for w in watched for x in (w.conn, w.proc.sentinel)]
                         + ([] if stop is None else [stop]), timeout))
        for w in watched:
            rows: Any = None  # (the worker's message: its rows)
            error: str | None = None
            if w.conn in ready:
                try:
                    rows = w.conn.recv()
                except (EOFError, OSError):  # the worker died: its pipe closed
                    w.proc.join(_GRACE_S)
                    error = f"the worker process {describe_exit(w.proc.exitcode)}"
                else:
                    if not w.ready:  # its first message: ready for a batch
                        w.ready, dead_at_start = True, 0
                        continue
            elif w.proc.sentinel in ready:
                w.proc.join(_GRACE_S)
                error = f"the worker process {describe_exit(w.proc.exitcode)}"
            elif time.monotonic() >= w.deadline:
                error = (f"TimeoutError: the run exceeded the wall-clock limit of {limit_s:g} s "
                         f"a run; its worker was killed")
                w.proc.kill()
            else:
                continue
            batch, w.batch = w.batch, None
            if error is not None and w.proc.exitcode == -signal.SIGTERM:
                # SIGTERM to the process group (a service stopped): an interruption, not a
                # failure of the runs (they stay to do; the parent's own signal follows)
                raise KeyboardInterrupt
            if error is not None:
                pool[pool.index(w)] = _replace(w, ctx)
                if batch is None:  # died while starting: its successor takes the next batch
                    dead_at_start += 1
                    if dead_at_start > 2 * len(pool):
                        raise HycosimError(f"the sweep's worker processes die as they start "
                                           f"(the last one {describe_exit(w.proc.exitcode)}); "
                                           f"try `hycosim run` on the base scenario.")
                    continue
                if not error.startswith("TimeoutError"):
                    error = f"WorkerDied: {error} while running it{_files(batch)}"
                rows = failed_rows(batch, error)
            yield rows


def _replace(w: _Worker, ctx) -> _Worker:
    w.stop()
    return _Worker(ctx, w.run)


@contextlib.contextmanager
def local_pool(tasks: list[list[dict]], workers: int, *,
               run: Callable[[list[dict]], list[dict]], limit_s: float | None = None,
               stop: StopRequest | None = None) -> Iterator[Iterator[list[dict]]]:
    """Rows of each batch of ``tasks`` as it finishes, from ``workers`` supervised processes.

    Parameters
    ----------
    tasks : list of batches
        Each a list of tasks of :func:`studies.sweep.spec.expand` (see
        :func:`studies.sweep.execute.batches`).
    workers : int
        Worker processes.
    run : callable
        What a worker does with a batch: its rows (:func:`studies.sweep.execute.run_batch`;
        a module-level function, since workers are spawned).
    limit_s : float, optional
        Wall-clock limit of one run, s; a batch of k runs gets k times as much.
    stop : StopRequest, optional
        Once set, the rows stop with ``KeyboardInterrupt`` and the workers are ended.
    """
    ctx = mp.get_context("spawn")
    pool: list[_Worker] = []
    try:
        pool.extend(_Worker(ctx, run) for _ in range(max(1, min(workers, len(tasks) or 1))))
        yield _supervise(tasks, limit_s, pool, ctx, stop)
    finally:
        for w in pool:  # SIGTERM to all first, so their grace periods overlap
            with contextlib.suppress(OSError):
                w.conn.close()
            if w.proc.is_alive():
                w.proc.terminate()
        for w in pool:
            w.stop()
