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
import threading
import time
from collections.abc import Callable, Iterator
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

from ..isolate import describe_exit, watch_parent

__all__ = ["SharedPool", "StopRequest", "failed_rows", "local_pool", "pids_cpu_s", "pool_pids"]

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


class _Batches:
    """The batches a pool has still to give out: a fixed list, in its order (a sweep's)."""

    #: More batches may come later (:class:`SharedPool`'s queue), and a readable file
    #: descriptor that says so (None: none ever comes).
    open = False
    wake: Any = None

    def __init__(self, batches: list[list[dict]]):
        self._pending = list(reversed(batches))

    def __bool__(self) -> bool:
        return bool(self._pending)

    def take(self) -> list[dict]:
        return self._pending[-1]

    def taken(self) -> None:
        self._pending.pop()

    def drain(self) -> None:
        """Nothing to drain: a fixed list has no wake-up."""


def _supervise(batches: list[list[dict]], limit_s: float | None,
               pool: list[_Worker], ctx, stop: StopRequest | None = None
               ) -> Iterator[list[dict]]:
    for _, rows in _serve(_Batches(batches), limit_s, pool, ctx, stop):
        yield rows


def _serve(pending, limit_s: float | None, pool: list[_Worker], ctx,
           stop: StopRequest | None = None, halt: StopRequest | None = None
           ) -> Iterator[tuple[list[dict], list[dict]]]:
    """``(batch, rows)`` of each batch of ``pending`` (:class:`_Batches` or a
    :class:`SharedPool`'s queue) as a worker of ``pool`` finishes it; a worker that dies
    or outlives its batch's limit fails that batch's runs and is replaced. Ends when
    ``pending`` is empty and closed and no batch is under way. ``halt`` stops it as
    ``stop`` does (the pool's own request, beside a caller's)."""
    from hycosim.automaton.exceptions import HycosimError

    dead_at_start = 0
    while pending or pending.open or any(w.batch is not None for w in pool):
        if any(x is not None and x.is_set() for x in (stop, halt)):
            # as Ctrl-C (after the rows already in: they are finished runs); the pool stops
            raise KeyboardInterrupt
        for w in pool:
            if w.ready and w.batch is None and pending:
                try:
                    w.give(pending.take(), limit_s)
                except OSError:  # the worker died idle: the batch goes to its successor
                    w.batch = None
                    pool[pool.index(w)] = _replace(w, ctx)
                    continue
                pending.taken()
        # the busy workers, and those still starting while batches wait (or may come)
        waiting = bool(pending) or pending.open
        watched = [w for w in pool if w.batch is not None or (waiting and not w.ready)]
        soonest = min((w.deadline for w in watched if w.batch is not None), default=math.inf)
        timeout = None if soonest == math.inf else max(0.0, soonest - time.monotonic())
        extra = [x for x in (stop, halt, pending.wake) if x is not None]
        ready = set(wait([x for w in watched for x in (w.conn, w.proc.sentinel)] + extra,
                         timeout))
        if pending.wake is not None and pending.wake in ready:
            pending.drain()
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
            if batch is not None:  # (always: a worker still starting sent no rows)
                yield batch, rows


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


class _Queue:
    """:class:`SharedPool`'s batches still to give out, costliest first, fed by several
    sweeps from their own threads; ``wake`` (a socket) is readable when batches came."""

    def __init__(self) -> None:
        import heapq
        import itertools

        self._heapq, self._seq = heapq, itertools.count()
        self._lock = threading.Lock()
        self._heap: list[tuple[float, int, list[dict]]] = []
        self._held: list[dict] | None = None  # taken, not yet given (see take)
        self.open = True
        self.wake, self._w = socket.socketpair()
        for x in (self.wake, self._w):
            x.setblocking(False)

    def __bool__(self) -> bool:
        with self._lock:
            return self._held is not None or bool(self._heap)

    def take(self) -> list[dict]:
        """The costliest batch; it stays this one until :meth:`taken` (a worker that died
        idle did not get it: its successor does)."""
        with self._lock:
            if self._held is None:
                self._held = self._heapq.heappop(self._heap)[2]
            return self._held

    def taken(self) -> None:
        with self._lock:
            self._held = None

    def push(self, batches: list[list[dict]], cost: Callable[[list[dict]], float]) -> None:
        with self._lock:
            for b in batches:
                self._heapq.heappush(self._heap, (-float(cost(b)), next(self._seq), b))
        self._poke()

    def drop(self, ids: set[int]) -> None:
        """Drop the batches of ``ids`` (``id(batch)``) not given out yet."""
        with self._lock:
            self._heap = [e for e in self._heap if id(e[2]) not in ids]
            self._heapq.heapify(self._heap)
            if self._held is not None and id(self._held) in ids:
                self._held = None

    def close(self) -> None:
        self.open = False
        self._poke()

    def _poke(self) -> None:
        with contextlib.suppress(OSError):  # full: a wake-up is pending already
            self._w.send(b"\0")

    def drain(self) -> None:
        with contextlib.suppress(OSError):
            while self.wake.recv(4096):
                pass

    def release(self) -> None:
        self.wake.close()
        self._w.close()


class SharedPool:
    """One set of supervised worker processes (as :func:`local_pool`'s) serving several
    sweeps at once: each sweep, from its own thread, hands its batches to :meth:`rows`
    (``run_sweep(executor=pool.rows)``) and gets its own batches' rows as they finish.

    The workers are started once for all the sweeps, and every sweep's batches wait in
    one queue, the costliest first (``cost(batch)``, any unit; default: its runs), so that
    the pool does not wait at the end of each sweep on that sweep's longest batch, and the
    long batches do not come last. A worker that dies or outlives its limit fails its
    batch's runs only, as in :func:`local_pool`; ``stop`` (a :class:`StopRequest`) ends
    every sweep's rows with ``KeyboardInterrupt``, and so does :meth:`halt`. Used as a
    context manager: on leaving it the pool waits for the batches under way (halted on
    an exception) and ends its workers.
    """

    def __init__(self, workers: int, *, run: Callable[[list[dict]], list[dict]],
                 cost: Callable[[list[dict]], float] | None = None,
                 limit_s: float | None = None, stop: StopRequest | None = None):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"`workers` must be an int >= 1; got {workers!r}.")
        self._ctx = mp.get_context("spawn")
        self._cost = cost if cost is not None else len
        self._queue = _Queue()
        self._halt = StopRequest()
        self._lock = threading.Lock()
        self._sinks: dict[int, Any] = {}
        self._error: BaseException | None = None
        self._workers: list[_Worker] = []
        try:
            self._workers.extend(_Worker(self._ctx, run) for _ in range(workers))
        except BaseException:
            self._end_workers()
            raise
        self._thread = threading.Thread(target=self._drive, args=(limit_s, stop),
                                        name="hycosim-shared-pool", daemon=True)
        self._thread.start()

    def _drive(self, limit_s: float | None, stop: StopRequest | None) -> None:
        try:
            for batch, rows in _serve(self._queue, limit_s, self._workers, self._ctx, stop,
                                      self._halt):
                with self._lock:
                    sink = self._sinks.pop(id(batch), None)
                if sink is not None:  # (None: its sweep stopped before it finished)
                    sink.put(rows)
        except BaseException as exc:  # noqa: BLE001 - every sweep hears of it
            with self._lock:
                self._error = exc
                sinks = list(self._sinks.values())
            for sink in sinks:
                sink.put(exc)

    @contextlib.contextmanager
    def rows(self, batches: list[list[dict]]) -> Iterator[Iterator[list[dict]]]:
        """The rows of each of ``batches`` as it finishes (``run_sweep``'s ``executor``);
        on leaving, the batches not yet given to a worker are dropped."""
        import queue

        sink: queue.SimpleQueue = queue.SimpleQueue()
        with self._lock:
            if self._error is not None:
                raise KeyboardInterrupt if isinstance(self._error, KeyboardInterrupt) \
                    else self._error
            for b in batches:
                self._sinks[id(b)] = sink
        self._queue.push(batches, self._cost)

        def results() -> Iterator[list[dict]]:
            for _ in batches:
                got = sink.get()
                if isinstance(got, KeyboardInterrupt):
                    raise KeyboardInterrupt
                if isinstance(got, BaseException):
                    raise got
                yield got

        try:
            yield results()
        finally:
            ids = {id(b) for b in batches}
            self._queue.drop(ids)
            with self._lock:
                for i in ids:
                    self._sinks.pop(i, None)

    def pids(self) -> list[int]:
        """The worker processes' ids (those alive now: a worker that died was replaced)."""
        return [w.proc.pid for w in self._workers if w.proc.pid is not None]

    def halt(self) -> None:
        """Stop now: every sweep's rows end with ``KeyboardInterrupt`` (the batches under
        way are dropped when the pool is left)."""
        self._halt.set()

    def close(self, halt: bool = False) -> None:
        """No more batches: wait for those under way (``halt``: stop at once) and end the
        workers."""
        if halt:
            self.halt()
        self._queue.close()
        self._thread.join()
        self._end_workers()
        self._queue.release()
        self._halt.close()

    def _end_workers(self) -> None:
        for w in self._workers:  # SIGTERM to all first, so their grace periods overlap
            with contextlib.suppress(OSError):
                w.conn.close()
            if w.proc.is_alive():
                w.proc.terminate()
        for w in self._workers:
            w.stop()

    def __enter__(self) -> SharedPool:
        return self

    def __exit__(self, kind, exc, tb) -> None:
        self.close(halt=kind is not None)


def pids_cpu_s(pids) -> float:
    """CPU seconds (user and system, with their waited-for children) of the running
    processes ``pids`` (Linux: ``/proc/<pid>/stat``; elsewhere, or for one gone, 0)."""
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    total = 0.0
    for pid in pids:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        total += sum(int(v) for v in fields[11:15]) / tick
    return total


def pool_pids(pool) -> list[int]:
    """The worker processes of a ``ProcessPoolExecutor`` (its private table; none when it
    has none)."""
    return [p.pid for p in (getattr(pool, "_processes", None) or {}).values()
            if p.pid is not None]
