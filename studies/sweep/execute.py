"""Running a sweep: one run or one batch of seeds, the worker pools (local, Dask) and
:func:`run_sweep`, which drives them and writes the outputs."""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from hycosim.automaton.atomic import write_text
from hycosim.automaton.exceptions import HycosimError, ParameterError
from hycosim.automaton.progress import Progress

from .pool import StopRequest, failed_rows, local_pool, single_threaded_blas
from .report import aggregate, sweep_figures, write_report
from .spec import _HINT, MAX_RUNS, STATUSES, expand, load_spec
from .store import RowStore, write_tables


def flatten_summary(summary: dict) -> dict:
    """The scalar columns of a run's ``summary.json``.

    Every metric of ``summary['metrics']`` (per-agent lists as ``name[i]``, nested
    lists as ``name[i][j]``), ``switches`` (their count), ``time_in_tube_s[i]``, and
    the solver's fallback, projection and softened-plan counts. Timing other than the
    run's wall time is left out, so two runs of one case and seed give identical rows.
    """
    out: dict[str, Any] = {}

    def put(name, v):
        if isinstance(v, dict):
            for k, x in v.items():
                put(f"{name}.{k}", x)
        elif isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                put(f"{name}[{i}]", x)
        elif isinstance(v, (bool, int, float)) or v is None:
            out[name] = v

    for k, v in (summary.get("metrics") or {}).items():
        put(k, v)
    if "switches" in summary or "model" not in summary:  # a model has no switch of ours
        out["switches"] = len(summary.get("switches", []))
    put("time_in_tube_s", summary.get("time_in_tube_s", []))
    solver = summary.get("solver") or {}
    for k in ("fallbacks", "tube_inputs_projected", "softened"):
        if k in solver:
            out[f"solver.{k}"] = solver[k]
    return out


def model_metrics(rows: list[dict], varied: list[str]) -> list[str]:
    """The metric names of a model's rows: each column that is not the run's own (key,
    case, seed, status, error, times, the varied keys), a per-component family
    ``name[i]`` as ``name``."""
    import re

    own = {"key", "case", "seed", "status", "error", "wall_time_s", "cpu_time_s"}
    out: list[str] = []
    for r in rows:
        if r.get("status") == "failed":
            continue
        for k in r:
            m = re.sub(r"\[\d+\](\[\d+\])*$", "", k)
            if k not in own and k not in varied and m not in out:
                out.append(m)
    return out


def run_task(task: dict) -> dict:
    """Run one task of :func:`expand` and return its result row; never raises.

    A run that raises gives a row with status ``failed`` and the error's text; a
    ``keep_traces`` directory in the task gets the run's ``trace.npz`` and
    ``summary.json`` under the run's key.
    """
    from ..model import is_model, load_model, simulate_model
    from ..scenario import load_scenario
    from ..simulation import simulate_scenario

    row: dict[str, Any] = {"key": task["key"], "case": task["case"], "seed": task["seed"]}
    row.update(task["values"])
    wall, cpu = time.perf_counter(), time.process_time()

    def times():
        # CPU time is what a run costs even on a machine shared with other work.
        return {"wall_time_s": time.perf_counter() - wall, "cpu_time_s": time.process_time() - cpu}

    try:
        if is_model(task["base"]):
            trace, summary = simulate_model(load_model(task["base"], task["overrides"]))[0]
        else:
            sc = load_scenario(task["base"], task["overrides"])
            trace, summary, _ = simulate_scenario(sc, controller=None)
    except Exception as exc:  # noqa: BLE001 - a sweep records every failure and goes on
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}", **times())
        return row
    row.update(times())
    return _finish_row(row, task, trace, summary)


def _finish_row(row: dict, task: dict, trace, summary: dict) -> dict:
    error = summary.get("error", "")
    if isinstance(error, dict):  # a run that failed part-way: its error report's message
        error = f"{error.get('type') or 'SimulationError'}: {error.get('message', '')}"
    row.update(status=summary.get("status", "ok"), error=error)
    row.update(flatten_summary(summary))
    if task.get("keep_traces"):
        d = Path(task["keep_traces"]) / task["key"]
        d.mkdir(parents=True, exist_ok=True)
        trace.save_npz(d / "trace.npz")
        (d / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return row


def run_batch(batch: list[dict]) -> list[dict]:
    """Run tasks of one case that differ only in their seed, as one fleet of independent
    copies (:func:`studies.simulation.simulate_seeds`, each copy equal to its own run to 1e-9;
    a model only if it declares ``BATCH = True``, see :mod:`studies.model`); one row per
    task, ``wall_time_s`` and ``cpu_time_s`` the batch's shares. A batch of one, or one
    whose fleet run fails or cannot be built, runs its tasks one by one (so a failure is
    the failing seed's alone).

    A batch of several cases (:func:`batches` with ``fleet``: tunings of one architecture
    that differ only in its controller's tables, each case with the same seeds) runs as
    one fleet of tuning groups (:func:`studies.simulation.simulate_tunings`, each run equal
    to its own); if that fleet fails or cannot be built, each case runs as its own batch.
    """
    if len(batch) == 1:
        return [run_task(batch[0])]
    cases: dict[int, list[dict]] = {}
    for t in batch:
        cases.setdefault(t["case"], []).append(t)
    if len(cases) > 1:
        rows = _run_tunings(list(cases.values()))
        return rows if rows is not None else [r for c in cases.values() for r in run_batch(c)]
    from ..model import is_model, load_model, simulate_model
    from ..scenario import load_scenario
    from ..simulation import simulate_seeds

    wall, cpu = time.perf_counter(), time.process_time()
    keep = any(t.get("keep_traces") for t in batch)
    try:
        seeds = [t["seed"] for t in batch]
        if is_model(batch[0]["base"]):
            ms = load_model(batch[0]["base"], batch[0]["overrides"])
            if not ms.batch:  # the model cannot build many seeds at once
                return [run_task(t) for t in batch]
            runs = simulate_model(ms, seeds=seeds)
        else:
            sc = load_scenario(batch[0]["base"], batch[0]["overrides"])
            runs, _ = simulate_seeds(sc, seeds, traces=keep)
    except Exception:  # noqa: BLE001 - e.g. a sensing range: the runs go one by one
        return [run_task(t) for t in batch]
    if any(s.get("status") == "failed" for _, s in runs):
        return [run_task(t) for t in batch]
    return _batch_rows(batch, runs, wall, cpu)


def _batch_rows(batch: list[dict], runs: list, wall: float, cpu: float) -> list[dict]:
    """The rows of a batch's runs, each with its share of the batch's wall and CPU time."""
    share = {"wall_time_s": (time.perf_counter() - wall) / len(batch),
             "cpu_time_s": (time.process_time() - cpu) / len(batch)}
    rows = []
    for t, (trace, summary) in zip(batch, runs, strict=True):
        row = {"key": t["key"], "case": t["case"], "seed": t["seed"], **t["values"], **share}
        rows.append(_finish_row(row, t, trace, summary))
    return rows


def _run_tunings(cases: list[list[dict]]) -> list[dict] | None:
    """The rows of several cases (each its tasks, one per seed, every case the same seeds)
    as one fleet of tuning groups, or None when that fleet cannot be built or fails."""
    from ..scenario import load_scenario
    from ..simulation import simulate_tunings

    wall, cpu = time.perf_counter(), time.process_time()
    keep = any(t.get("keep_traces") for c in cases for t in c)
    try:
        scs = [load_scenario(c[0]["base"], c[0]["overrides"]) for c in cases]
        runs, _ = simulate_tunings(scs, [t["seed"] for t in cases[0]], traces=keep)
    except Exception:  # noqa: BLE001 - the cases then go one by one (their own batches)
        return None
    if any(s.get("status") == "failed" for _, s in runs):
        return None
    return _batch_rows([t for c in cases for t in c], runs, wall, cpu)


def stack_key(task: dict) -> str | None:
    """What the runs of one fleet of tuning groups share (:func:`batches` with ``fleet``):
    the scenario but for its controller's tables (:func:`studies.builder.tuning_key`),
    its architecture's kind and the settings that shape its block
    (``Architecture.group_by``); None for a run that joins no other case's (a model, an
    architecture that serves no tuning groups, a sensing range)."""
    from ..model import is_model

    if is_model(task["base"]):
        return None
    from ..builder import tuning_key
    from ..controllers import architecture
    from ..scenario import load_scenario

    try:
        sc = load_scenario(task["base"], task["overrides"])
    except Exception:  # noqa: BLE001 - it fails as its own run, and says why
        return None
    arch = architecture(sc.controller.kind)
    if not arch.groups or sc.formation.sensing_range:
        return None
    shape = {f: getattr(sc.controller[arch.kind], f) for f in arch.group_by}
    return json.dumps([arch.kind, shape, tuning_key(sc)], sort_keys=True, default=str)


def batches(tasks: list[dict], size: int, fleet: int | None = None) -> list[list[dict]]:
    """Tasks grouped by case into batches of up to ``size`` seeds (1: no batching).

    With ``fleet`` (agents), the cases that :func:`stack_key` puts together and that run
    the same seeds go into batches of whole cases, each of at most ``fleet`` agents (at
    least one case): one fleet of tuning groups each (:func:`run_batch`); the others are
    batched by seeds as without it."""
    if fleet is None:
        return _seed_batches(tasks, size)
    by_case: dict[int, list[dict]] = {}
    for t in tasks:
        by_case.setdefault(t["case"], []).append(t)
    pools: dict[tuple, list[list[dict]]] = {}
    alone: list[dict] = []
    for ts in by_case.values():
        key = stack_key(ts[0]) if len(ts) > 1 or len(by_case) > 1 else None
        if key is None:
            alone += ts
            continue
        pools.setdefault((key, tuple(t["seed"] for t in ts)), []).append(ts)
    from ..scenario import load_scenario

    out = _seed_batches(alone, size)
    for group in pools.values():
        agents = load_scenario(group[0][0]["base"], group[0][0]["overrides"]).formation.agents
        per = max(1, fleet // max(1, agents * len(group[0])))  # cases per fleet
        k = math.ceil(len(group) / per)  # as few fleets as fit, of even size
        per = math.ceil(len(group) / k)
        for a in range(0, len(group), per):
            out.append([t for ts in group[a:a + per] for t in ts])
    return out


def _seed_batches(tasks: list[dict], size: int) -> list[list[dict]]:
    out: list[list[dict]] = []
    for t in tasks:
        if out and len(out[-1]) < size and out[-1][0]["case"] == t["case"]:
            out[-1].append(t)
        else:
            out.append([t])
    return out


# ---------------------------------------------------------------------------- executors

#: Seconds to reach a Dask scheduler and hear its handshake before giving up.
DASK_CONNECT_TIMEOUT_S = 10.0
_DASK_ADDRESS = re.compile(r"^(?:(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*)://)?"
                           r"(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>\d+)/?$")


def check_dask_address(address: str) -> str:
    """``address`` as ``tcp://HOST:PORT`` or ``tls://HOST:PORT`` (a bare ``HOST:PORT`` is
    TCP); ``ParameterError`` naming what is wrong otherwise."""
    m = _DASK_ADDRESS.match(address.strip())
    if not m:
        raise ParameterError(f"`--dask` must be 'local' or a scheduler address "
                             f"tcp://HOST:PORT (or tls://HOST:PORT); got {address!r}.")
    scheme = (m["scheme"] or "tcp").lower()
    if scheme not in ("tcp", "tls"):
        raise ParameterError(f"`--dask` scheme must be tcp:// or tls:// (a Dask scheduler's "
                             f"own, not {scheme}://); got {address!r}.")
    port = int(m["port"])
    if not 0 < port < 65536:
        raise ParameterError(f"`--dask` port must be in [1, 65535]; got {port} in {address!r}.")
    if scheme == "tls":
        import dask

        if not dask.config.get("distributed.comm.tls.ca-file", None):
            raise ParameterError(f"`--dask` {address!r}: a tls:// scheduler needs Dask's TLS "
                                 f"settings (distributed.comm.tls.ca-file and the client's "
                                 f"certificate in the Dask configuration).")
    return f"{scheme}://{m['host']}:{port}"


def _reachable(address: str, limit: float) -> None:
    """ParameterError at once when nothing listens at ``address`` (a refused connection:
    Dask's own connect would retry it until its time limit and then say it timed out)."""
    import socket

    host, _, port = address.partition("://")[2].rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=limit):
            pass
    except ConnectionRefusedError:
        raise ParameterError(f"`--dask` {address!r}: nothing listens there (connection "
                             f"refused); start the scheduler (dask scheduler --port "
                             f"{port}) or check the address.") from None
    except (OSError, ValueError):
        return  # unreachable or slow: Dask's connect says it in its words


def _probe_scheduler(address: str) -> None:
    """Ask ``address`` who it is, within :data:`DASK_CONNECT_TIMEOUT_S`; ParameterError
    unless a Dask scheduler answers."""
    import asyncio

    from distributed.comm import connect

    limit = DASK_CONNECT_TIMEOUT_S
    _reachable(address, limit)

    async def identity():
        comm = await connect(address, timeout=limit)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            await comm.close()

    try:
        who = asyncio.run(asyncio.wait_for(identity(), limit))
    except (asyncio.TimeoutError, TimeoutError):
        raise ParameterError(f"`--dask` {address!r}: no Dask scheduler answered within "
                             f"{limit:g} s (is that port a Dask scheduler's?).") from None
    except OSError as exc:
        raise ParameterError(f"`--dask` could not connect to the scheduler at {address!r}: "
                             f"{' '.join(str(exc).split()) or type(exc).__name__}.") from None
    except Exception as exc:  # noqa: BLE001 - whatever a stranger sends back
        raise ParameterError(f"`--dask` {address!r} does not speak Dask's protocol "
                             f"({type(exc).__name__}): not a Dask scheduler.") from None
    kind = who.get("type") if isinstance(who, dict) else None
    if kind != "Scheduler":
        raise ParameterError(f"`--dask` {address!r} is not a Dask scheduler (it says it is "
                             f"{kind or 'nothing Dask knows'}).")


class SchedulerLost(HycosimError, RuntimeError):
    """Runs of a sweep that the Dask scheduler cancelled (it went away, or cancelled them)
    before they finished: not failed runs, runs still to do (``--resume`` runs them)."""

    def __init__(self, message: str, left: int):
        super().__init__(message)
        self.left = left


def _completed(futures: list, stop: StopRequest | None) -> Iterator:
    """``futures`` as they finish (``as_completed``); with ``stop``, checked every 0.1 s
    while none is ready (``KeyboardInterrupt`` once it is set, as Ctrl-C would)."""
    from dask.distributed import as_completed

    done = as_completed(futures)
    if stop is None:
        yield from done
        return
    while not done.is_empty():
        if stop.is_set():
            raise KeyboardInterrupt
        if done.has_ready():
            yield from done.next_batch(block=False)
        else:
            stop.wait(0.1)


def dask_rows(futures: list, tasks: list[list[dict]], stop: StopRequest | None = None
              ) -> Iterator[list[dict]]:
    """The rows of each batch of ``tasks`` as its Dask future (of ``run_batch``) finishes.

    A future that raised fails its batch's runs (a lost worker fails its runs only); a
    cancelled one (the scheduler lost, ``scheduler-connection-lost``) yields nothing, and
    :class:`SchedulerLost` is raised at the end: those runs were never finished, so they
    stay to do, and ``--resume`` runs them (``--retry-failed`` is for real failures).
    ``stop`` (a :class:`~studies.sweep.pool.StopRequest`) ends the rows with
    ``KeyboardInterrupt`` once set."""
    index = {f.key: b for f, b in zip(futures, tasks, strict=True)}
    left, why = 0, ""
    for fut in _completed(futures, stop):
        if fut.cancelled():
            left += len(index[fut.key])
            if not why:
                try:
                    fut.result()
                except BaseException as exc:  # noqa: BLE001 - its text is the reason
                    why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            continue
        try:
            yield fut.result()
        except Exception as exc:  # noqa: BLE001 - a lost worker fails its runs only
            yield failed_rows(index[fut.key], f"{type(exc).__name__}: {exc}")
    if left:
        raise SchedulerLost(f"the Dask scheduler cancelled {left} runs before they finished "
                            f"({why or 'cancelled'})", left)


@contextlib.contextmanager
def dask_pool(tasks: list[list[dict]], address: str, workers: int,
              stop: StopRequest | None = None) -> Iterator[Iterator[list[dict]]]:
    """Rows of each batch of ``tasks`` as it finishes, from a Dask distributed cluster.

    ``address`` is a scheduler address or ``"local"`` for a ``LocalCluster`` of
    ``workers`` single-threaded processes (no dashboard); ``stop`` as for
    :func:`dask_rows`.
    """
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ParameterError(f"`--dask` needs dask.distributed: {_HINT}") from None
    cluster = client = None
    try:
        with single_threaded_blas():
            if address == "local":
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                       processes=True, dashboard_address=None)
            else:
                address = check_dask_address(address)
                _probe_scheduler(address)
            try:
                client = Client(cluster if cluster is not None else address,
                                timeout=f"{DASK_CONNECT_TIMEOUT_S:g}s")
            except (OSError, TimeoutError) as exc:
                raise ParameterError(f"`--dask` could not connect to the scheduler at "
                                     f"{address!r}: {exc}") from None
        # A lambda travels by value, so the probe reaches workers that lack hycosim.
        probe = client.run(lambda: __import__("importlib.util").util.find_spec(
            "hycosim.studies.sweep") is not None)
        missing = [w for w, ok in probe.items() if not ok]
        if missing:
            raise ParameterError(f"`--dask` {address!r}: workers {', '.join(missing)} cannot "
                                 f"import hycosim.studies.sweep; install hycosim (this version) on "
                                 f"them.")
        futures = client.map(run_batch, tasks, pure=False)
        yield dask_rows(futures, tasks, stop)
    finally:
        if client is not None:
            client.close()  # releases (and so cancels) the runs not yet finished
        if cluster is not None:
            cluster.close()


class SweepResult:
    """What :func:`run_sweep` did: rows (current tasks only, in case and seed order),
    aggregates, counts and the wall time of this invocation."""

    def __init__(self, cases, rows, aggregates, total, done, wall_time_s, executor,
                 interrupted, signal=None, lost=None):
        #: Why the Dask scheduler's cancelled runs were left (interrupted, no signal).
        self.lost: str | None = lost
        self.cases, self.rows, self.aggregates = cases, rows, aggregates
        self.total, self.done, self.wall_time_s = total, done, wall_time_s
        self.executor, self.interrupted, self.signal = executor, interrupted, signal

    @property
    def cpu_time_s(self) -> float:
        """CPU seconds of the finished runs: their cost, however busy the machine was."""
        return float(sum(r.get("cpu_time_s") or 0.0 for r in self.rows))

    @property
    def complete(self) -> bool:
        return self.done == self.total


#: The files a sweep writes at the end of each invocation, through the output folder's
#: staging (``runs.jsonl``, ``spec.json`` and ``traces/`` are written in place as it goes).
SWEEP_FILES = ("runs.csv", "runs.parquet", "sweep.json", "REPORT.md", "figures")
_IN_PLACE = ("runs.jsonl", "spec.json", "traces")
#: Batches per worker that ``batch="auto"`` aims at (small enough to keep the load even),
#: and the largest batch it makes.
_AUTO_BATCHES_PER_WORKER, _AUTO_BATCH_MAX = 4, 50


def auto_batch(todo: int, workers: int) -> int:
    """The batch size of ``batch="auto"``: about four batches per worker, at most 50 seeds."""
    return max(1, min(_AUTO_BATCH_MAX, math.ceil(todo / (_AUTO_BATCHES_PER_WORKER * workers))))


class _Terminated(KeyboardInterrupt):
    """SIGTERM while the runs go: stops the sweep as Ctrl-C does."""


#: What a resumed sweep must share with the one in its folder (its seeds may grow).
_SAME = ("base", "model", "set", "grid", "cases")


def _same_sweep(out: Path, spec: dict) -> None:
    """Refuse to resume, in ``out``, a sweep of another spec than the one stored there (its
    rows would stand beside runs of another sweep, and the tables of the two mix)."""
    try:
        old = json.loads((out / "spec.json").read_text())
    except (OSError, ValueError):
        return  # no record (an older version's folder): nothing to compare
    new = json.loads(json.dumps(spec))
    diff = [k for k in _SAME if old.get(k) != new.get(k)]
    if diff:
        raise ParameterError(f"`--resume`: `--out` {str(out)!r} holds a sweep of another spec "
                             f"(its {', '.join(diff)} differ); resume it with its own spec, "
                             f"start anew with --force, or choose another --out.")


def _signal_name(ended: BaseException, stop: StopRequest | None) -> str:
    """The signal that stopped a sweep: the stop request's, else SIGTERM or SIGINT."""
    if stop is not None and stop.signum is not None:
        return signal.Signals(stop.signum).name
    return "SIGTERM" if isinstance(ended, _Terminated) else "SIGINT"


@contextlib.contextmanager
def _sigterm_stops():
    """SIGTERM raises :class:`_Terminated` in the block (main thread only; else as it was)."""
    def stop(signum, frame):
        raise _Terminated

    try:
        old = signal.signal(signal.SIGTERM, stop)
    except ValueError:  # not the main thread: signals are not ours to handle
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def run_sweep(spec: str | Path | dict, out: str | Path, *, workers: int | None = None,
              dask: str | None = None, resume: bool = False, keep_traces: bool = False,
              figures: bool = True, progress: bool | None = None,
              executor: Callable | None = None, batch: int | str = 1,
              timeout: float | None = None, retry_failed: bool = False,
              force: bool = False, on_row: Callable[[dict], None] | None = None,
              stop: StopRequest | None = None, max_runs: int = MAX_RUNS,
              fleet: int | None = None) -> SweepResult:
    """Run a sweep; write the row store, the tables, ``sweep.json``, ``REPORT.md``, figures.

    Parameters
    ----------
    spec : path or dict
        The sweep spec (see the module docstring).
    out : path
        Output directory, written by the rules of :class:`studies.output.OutputDir`:
        locked while the sweep runs; a folder holding other results (a run's, a
        study's) is refused unless ``force``, and so is one holding runs of a sweep
        unless ``resume`` (finish it) or ``force`` (start it anew; with ``force``
        only the files hycosim wrote there are replaced).
    workers : int, optional
        Worker processes (default: the machine's CPU count; for ``dask="local"``, 2).
    dask : str, optional
        A Dask scheduler address, or ``"local"`` for a ``LocalCluster``.
    resume : bool
        Skip the runs already in ``out`` (by key), run the rest.
    keep_traces : bool
        Save each run's ``trace.npz`` and ``summary.json`` in ``out/traces/KEY/``.
    progress : bool, optional
        Report progress on stderr (:mod:`automaton.progress`: a bar with ETA on a
        terminal, else a plain line every few seconds); ``False`` for silence.
    executor : callable, optional
        ``executor(batches)`` returning a context manager that yields, as they
        finish, the row lists of :func:`run_batch` for the batches of
        :func:`batches`; replaces the pool (e.g. an in-process ``map`` for debugging).
    batch : int or "auto"
        Seeds of one case run together as one fleet of independent copies (see
        :func:`run_batch`); 1 runs every seed on its own, ``"auto"`` about four
        batches per worker (:func:`auto_batch`).
    timeout : float, optional
        Wall-clock limit of one run, s (default: the spec's ``timeout``, else none).
        A run past it fails and its worker is killed (local pool only).
    retry_failed : bool
        With ``resume``: run again the runs stored as failed.
    force : bool
        Replace the results in ``out`` (see ``out``).
    on_row : callable, optional
        Called with each finished row as it is stored (a caller's own progress).
    stop : StopRequest, optional
        Stops the sweep as SIGINT does, from another thread (a caller that runs it in a
        thread of its own, where signals do not reach: the study), as soon as it is set,
        and at once: the finished runs are in the row store, the tables and the report
        are left to the run that finishes it (``resume``) and the result has no
        aggregates; ``signal`` is the request's signal, if it names one.
    max_runs : int
        A spec of more runs (cases x seeds) is refused with the estimate of its work
        (:func:`studies.sweep.spec.load_spec`).
    fleet : int, optional
        Run the cases that differ only in their controller's tables (tunings of one
        architecture, each with the same seeds) together, as fleets of tuning groups of
        at most ``fleet`` agents (:func:`batches`, :func:`run_batch`): each run's row is
        its own run's; None: each case's seeds as ``batch`` says.

    Returns
    -------
    SweepResult
        ``interrupted`` is True when Ctrl-C or SIGTERM stopped it (``signal`` says
        which); the finished rows are kept.
    """
    from ..output import OutputDir, _remove

    if dask is not None and dask != "local":  # ('' is no address, not "no Dask")
        dask = check_dask_address(dask)  # before anything runs or is written
        _probe_scheduler(dask)  # a scheduler that is not there leaves no folder behind
    if retry_failed and not resume:
        raise ParameterError("`--retry-failed` reruns the failed runs of a sweep in --out; it "
                             "needs --resume.")
    if timeout is not None and not 0 < timeout < float("inf"):
        raise ParameterError(f"`timeout` (s of wall-clock time a run may take) must be a "
                             f"number > 0; got {timeout!r}.")
    if batch != "auto" and (isinstance(batch, bool) or not isinstance(batch, int) or batch < 1):
        raise ParameterError(f"`batch` must be an int >= 1 or 'auto'; got {batch!r}.")
    if fleet is not None and (isinstance(fleet, bool) or not isinstance(fleet, int)
                              or fleet < 1):
        raise ParameterError(f"`fleet` (the most agents of one fleet of tuning groups) must "
                             f"be an int >= 1 or None; got {fleet!r}.")
    spec = load_spec(spec, max_runs)
    limit = timeout if timeout is not None else spec["timeout"]
    cases, tasks = expand(spec)
    out = Path(out)
    # A folder with a sweep's row store is this command's own: --resume finishes it.
    ours = any((out / n).exists() for n in ("runs.jsonl", "spec.json"))
    folder = OutputDir(out, SWEEP_FILES, force=force or ours, last="sweep.json").open()
    t0 = time.perf_counter()
    ended: BaseException | None = None
    try:
        if ours and force and not resume:
            for name in _IN_PLACE:
                _remove(out / name)
        store = RowStore(out)
    except BaseException:
        folder.close()
        raise
    try:
        if store.rows and not resume:
            raise ParameterError(f"`--out` {str(out)!r} already holds {len(store.rows)} runs "
                                 f"of a sweep; pass --resume to finish it, --force to start "
                                 f"it anew, or choose another --out.")
        if store.rows and resume:
            _same_sweep(out, spec)
        again = ("interrupted", "failed") if retry_failed else ("interrupted",)
        finished = {r["key"]: r["status"] for r in store.rows}
        todo = [t for t in tasks if finished.get(t["key"], "interrupted") in again]
        if keep_traces:
            for t in todo:
                t["keep_traces"] = str(out / "traces")
        stopping = {} if stop is None else {"stop": stop}  # (a pool without a stop: as before)
        if dask:
            n = workers or 2
            label = f"dask LocalCluster, {n} workers" if dask == "local" else f"dask {dask}"
            make = executor or (lambda ts: dask_pool(ts, dask, n, **stopping))
        else:
            n = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
            label = f"local pool, {n} workers"
            make = executor or (lambda ts: local_pool(ts, n, run=run_batch, limit_s=limit,
                                                          **stopping))
        size = auto_batch(len(todo), n) if batch == "auto" else int(batch)
        write_text(out / "spec.json", json.dumps(spec, indent=2))
        bar = Progress(len(tasks), f"sweep {spec['name']}", "run", enabled=progress is not False,
                       done=len(tasks) - len(todo))
        if todo:
            try:
                if stop is not None and stop.is_set():
                    raise KeyboardInterrupt
                with _sigterm_stops(), make(batches(todo, size, fleet)) as results:
                    for got in results:
                        # a batch's finished rows stored together (one fsync), up to an
                        # interrupted run's
                        cut = next((i for i, r in enumerate(got)
                                    if r.get("status") == "interrupted"), len(got))
                        store.extend(got[:cut])
                        for row in got[:cut]:
                            if on_row is not None:
                                on_row(row)
                            bar.update(1, note=f"case {row['case']} seed {row['seed']}: "
                                               f"{row['status']}")
                            if row["status"] == "failed":
                                bar.write(f"case {row['case']} seed {row['seed']} failed: "
                                          f"{row.get('error') or '?'}")
                        if cut < len(got) or stop is not None and stop.is_set():
                            raise KeyboardInterrupt  # (a stop: an executor of a caller's)
            except (KeyboardInterrupt, SchedulerLost) as exc:  # Ctrl-C, SIGTERM, Dask lost
                ended = exc
            finally:
                bar.close()
        wall = time.perf_counter() - t0
        # The tables come from the file, so they hold exactly the rows the store holds.
        latest = {r["key"]: r for r in store.read()[0] if r.get("status") != "interrupted"}
        rows = [latest[t["key"]] for t in tasks if t["key"] in latest]
        if ended is not None and stop is not None and stop.is_set():
            # the caller's stop: at once (the finished runs are in the row store; the
            # tables and the report are the finishing run's, with resume)
            return SweepResult(cases, rows, [], len(tasks), len(rows), wall, label, True,
                               _signal_name(ended, stop))
        varied = list(dict.fromkeys(k for c in cases for k in c["values"]))
        if spec["metrics"] is None:  # a model's: every metric its runs report
            spec["metrics"] = model_metrics(rows, varied)
        result = SweepResult(cases, rows, aggregate(cases, rows, spec["metrics"]), len(tasks),
                             len(rows), wall, label, ended is not None,
                             None if ended is None or isinstance(ended, SchedulerLost) else
                             _signal_name(ended, stop),
                             lost=str(ended) if isinstance(ended, SchedulerLost) else None)
        staging = folder.staging
        write_tables(staging, rows, varied)
        # an interrupted sweep skips the figures, to end promptly
        figs = sweep_figures(staging / "figures", cases, rows, result.aggregates,
                             spec["metrics"], varied) if figures and rows and not ended else []
        doc = {"name": spec["name"], "base": spec["base"], "spec": spec, "runs": len(tasks),
               "finished": len(rows), "complete": result.complete,
               "interrupted": result.interrupted, "lost": result.lost, "executor": label,
               "wall_time_s": wall,
               "cpu_time_s": result.cpu_time_s,
               "status": {s: sum(r["status"] == s for r in rows) for s in STATUSES},
               "cases": result.aggregates}
        write_text(staging / "sweep.json", json.dumps(doc, indent=2))
        write_report(staging, spec, result, figs)
        folder.commit()
    finally:
        store.close()
        folder.close()
    return result

