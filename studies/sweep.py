"""``hycosim sweep``: many runs of one scenario over seeds and parameters.

A sweep spec is a TOML file::

    base = "paper-noise"                 # built-in name or a scenario file
    seeds = { start = 1, stop = 1000 }   # inclusive; or a list: seeds = [1, 2, 3]
    [set]                                # optional; scenario keys fixed for every run
    duration = 10.0
    [vary]                               # optional; scenario keys, a grid over the lists
    "controller.eps" = [0.0005, 0.0007, 0.001]
    "controller.kind" = ["hybrid", "mpc"]

Optional top-level keys: ``name`` (default: the spec file's stem), ``cases``
(an array of tables, each a case of scenario keys; with ``[vary]`` too, every
case runs on every grid point) and ``metrics`` (the metric names to aggregate
and draw; a per-agent metric stands for its columns ``name[i]`` and their
worst agent ``max(name)``).

Keys are the dotted scenario keys of ``hycosim run``'s scenario files
(``controller.eps``, ``formation.k2``, ``disturbance.noise_sigma``...).
Faults, a list of ``[[fault]]`` tables in the scenario, are addressed as
``fault.eta`` (every fault of the base scenario) or ``fault[0].eta`` (one of
them); ``fault`` alone replaces the whole list. Every case is loaded against
the scenario schema before anything runs, so a misspelt key fails at once.

Outputs in ``--out``: ``runs.jsonl`` (the row store, one line appended per
finished run), ``runs.parquet`` (with pyarrow) and ``runs.csv`` (one row per
run: case, seed, status, the varied keys, wall time, every scalar metric of
``summary.json`` with per-agent lists flattened as ``name[i]``), ``sweep.json``
and ``REPORT.md`` (per case mean, 95 % t confidence interval, min/max, counts
of violations and losses of control) and ``figures/``. Each run is keyed by a
hash of its loaded scenario and seed; ``--resume`` skips the runs already
stored, so an interrupted sweep finishes with every run exactly once. The
specs in ``studies/sweeps/`` run by name (``hycosim sweep eps``).
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import itertools
import json
import math
import os
import re
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from automaton.exceptions import ParameterError, did_you_mean

__all__ = [
    "SweepResult",
    "aggregate",
    "builtin_sweeps",
    "expand",
    "flatten_summary",
    "load_spec",
    "register",
    "run_sweep",
    "run_task",
]

_SPEC_KEYS = ("name", "base", "seeds", "set", "vary", "cases", "metrics")
DEFAULT_METRICS = ("formation_rms_error_m", "rms_position_error_m", "rms_attitude_error_rad",
                   "inter_agent_distance_cv", "constraint_violations", "switches")
_FAULT_KEY = re.compile(r"^fault(?:\[(\d+)\])?\.(\w+)$")
#: Statuses of a run (D17); an interrupted run is not a finished run.
STATUSES = ("ok", "lost-control", "failed", "interrupted")
_HINT = "pip install 'hycosim[sweep]'"


# ---------------------------------------------------------------------------- the spec

SWEEP_DIR = Path(__file__).parent / "sweeps"


def builtin_sweeps() -> list[str]:
    """The sweep specs shipped in ``studies/sweeps/`` (``hycosim sweep NAME``)."""
    return sorted(p.stem for p in SWEEP_DIR.glob("*.toml"))


def _flat(table: dict, prefix: str = "") -> dict:
    """TOML's bare dotted keys nest (``controller.eps = 1`` is a table); flatten them back."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flat(v, key))
        else:
            out[key] = v
    return out


def _seeds(value) -> list[int]:
    if isinstance(value, list):
        seeds = value
    elif isinstance(value, dict):
        extra = set(value) - {"start", "stop", "step"}
        if extra or "start" not in value or "stop" not in value:
            raise ParameterError(f"spec key `seeds` must be a list of ints or a table "
                                 f"{{start, stop[, step]}}; got {value!r}.")
        step = value.get("step", 1)
        if not all(isinstance(value[k], int) and not isinstance(value[k], bool)
                   for k in value) or step < 1:
            raise ParameterError(f"spec key `seeds` needs int start and stop and a step >= 1; "
                                 f"got {value!r}.")
        seeds = list(range(value["start"], value["stop"] + 1, step))
    else:
        raise ParameterError(f"spec key `seeds` must be a list of ints or a table "
                             f"{{start, stop[, step]}}; got {value!r}.")
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise ParameterError(f"spec key `seeds` must hold at least one int; got {value!r}.")
    if len(set(seeds)) != len(seeds):
        raise ParameterError(f"spec key `seeds` must not repeat a seed; got {value!r}.")
    return seeds


def load_spec(spec: str | Path | dict) -> dict:
    """Read and check a sweep spec (a TOML file or an already parsed dict).

    Returns
    -------
    dict
        ``name``, ``base`` (resolved: a built-in name or a path), ``seeds`` (list),
        ``set`` (dict), ``grid`` (dict key -> list), ``cases`` (list of dicts) and
        ``metrics`` (list). The scenario keys are not checked here: :func:`expand`
        loads every case against the scenario schema.
    """
    from .scenario import builtin_scenarios

    where = Path(".")
    if isinstance(spec, dict):
        data, name = dict(spec), "sweep"
    else:
        path = Path(spec)
        if not path.is_file() and str(spec) in builtin_sweeps():
            path = SWEEP_DIR / f"{spec}.toml"
        if not path.is_file():
            raise ParameterError(f"`spec` must be a built-in sweep ({', '.join(builtin_sweeps())})"
                                 f" or an existing TOML file; got {str(spec)!r}"
                                 f"{did_you_mean(str(spec), builtin_sweeps())}.")
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ParameterError(f"`spec` file {str(path)!r} is not valid TOML: {exc}") from None
        where, name = path.parent, path.stem
    for k in data:
        if k not in _SPEC_KEYS:
            raise ParameterError(f"unknown spec key `{k}`{did_you_mean(k, _SPEC_KEYS)}; "
                                 f"allowed: {', '.join(_SPEC_KEYS)}.")
    base = data.get("base")
    if not isinstance(base, str) or not base:
        raise ParameterError(f"spec key `base` must name a built-in scenario "
                             f"({', '.join(builtin_scenarios())}) or a scenario file; got "
                             f"{base!r}.")
    if base not in builtin_scenarios() and not Path(base).is_absolute() \
            and (where / base).is_file():
        base = str(where / base)  # a scenario file next to the spec
    for k in ("set", "vary"):
        if not isinstance(data.get(k, {}), dict):
            raise ParameterError(f"spec key `{k}` must be a table; got {data[k]!r}.")
    grid = _flat(data.get("vary", {}))
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise ParameterError(f"spec key `vary.{k}` must be a non-empty list of values; "
                                 f"got {v!r}.")
    cases = data.get("cases", [{}])
    if not isinstance(cases, list) or not cases or not all(isinstance(c, dict) for c in cases):
        raise ParameterError(f"spec key `cases` must be a non-empty array of tables; got "
                             f"{cases!r}.")
    cases = [_flat(c) for c in cases]
    fixed = _flat(data.get("set", {}))
    for k in [*fixed, *grid, *itertools.chain.from_iterable(cases)]:
        if k == "seed":
            raise ParameterError("scenario key `seed` is set by the spec key `seeds`, not by "
                                 "`set`, `vary` or `cases`.")
    metrics = data.get("metrics", list(DEFAULT_METRICS))
    if not isinstance(metrics, list) or not metrics \
            or not all(isinstance(m, str) for m in metrics):
        raise ParameterError(f"spec key `metrics` must be a non-empty list of metric names; "
                             f"got {metrics!r}.")
    name = data.get("name", name)
    if not isinstance(name, str):
        raise ParameterError(f"spec key `name` must be a string; got {name!r}.")
    seeds = _seeds(data["seeds"]) if "seeds" in data else None
    return {"name": name, "base": base, "seeds": seeds, "set": fixed, "grid": grid,
            "cases": cases, "metrics": metrics}


def _overrides(base_faults: list[dict], assignment: dict) -> dict:
    """Scenario overrides of ``load_scenario`` from sweep keys (``fault.eta`` -> ``fault``)."""
    over: dict[str, Any] = {}
    faults = None
    for key, value in assignment.items():
        m = _FAULT_KEY.match(key)
        if key == "fault":
            faults = [dict(f) for f in value] if isinstance(value, list) else value
        elif m:
            faults = faults if faults is not None else [dict(f) for f in base_faults]
            if not isinstance(faults, list) or not faults:
                raise ParameterError(f"sweep key `{key}` needs a fault to set, but the base "
                                     f"scenario has no [[fault]] table.")
            if m.group(1) is None:
                targets = faults
            else:
                i = int(m.group(1))
                if i >= len(faults):
                    raise ParameterError(f"sweep key `{key}`: fault index must be in "
                                         f"[0, {len(faults) - 1}]; got {i}.")
                targets = [faults[i]]
            for f in targets:
                f[m.group(2)] = value
        else:
            over[key] = value
    if faults is not None:
        over["fault"] = faults
    return over


def _identity(sc: dict) -> str:
    """A loaded scenario as text, without what does not change a run (name, file, seed)."""
    return json.dumps({k: v for k, v in sc.items() if k not in ("name", "source", "seed")},
                      sort_keys=True)


def _key(identity: str, seed: int) -> str:
    """A run's key: the same physical run has the same key however the spec spells it."""
    return hashlib.sha256(f"{identity}\nseed={seed}".encode()).hexdigest()[:16]


def expand(spec: dict) -> tuple[list[dict], list[dict]]:
    """The cases and the tasks (one per run) of a spec from :func:`load_spec`.

    Every case is loaded with :func:`studies.scenario.load_scenario`, so a key the
    scenario schema does not know, or a value it refuses, raises
    :class:`ParameterError` naming it before any run starts.

    Returns
    -------
    cases : list of dict
        ``index``, ``values`` (the varied keys and their values), ``label``.
    tasks : list of dict
        ``key`` (a hash of the loaded scenario and the seed), ``case``, ``seed``,
        ``base``, ``overrides`` (for ``load_scenario``), ``values``; in case order,
        then seed order.
    """
    from .scenario import load_scenario

    base_sc = load_scenario(spec["base"])
    seeds = spec["seeds"] or [base_sc["seed"]]
    names = list(spec["grid"])
    cases, tasks, seen = [], [], {}
    for explicit in spec["cases"]:
        for point in itertools.product(*spec["grid"].values()):
            values = {**explicit, **dict(zip(names, point))}
            assignment = {**spec["set"], **values}
            try:
                over = _overrides(base_sc["fault"], assignment)
                ident = _identity(load_scenario(spec["base"], over))
            except ParameterError as exc:
                label = ", ".join(f"{k}={v!r}" for k, v in values.items()) or "the base case"
                raise ParameterError(f"case {len(cases)} ({label}): {exc}") from None
            if ident in seen:
                raise ParameterError(f"case {len(cases)} repeats case {seen[ident]}: "
                                     f"{values!r}.")
            seen[ident] = len(cases)
            cases.append({"index": len(cases), "values": values, "label": _label(values)})
            for seed in seeds:
                o = {**over, "seed": seed}
                tasks.append({"key": _key(ident, seed), "case": len(cases) - 1,
                              "seed": seed, "base": spec["base"], "overrides": o,
                              "values": values})
    return cases, tasks


def _label(values: dict) -> str:
    return ", ".join(f"{k.split('.')[-1] if '[' not in k else k}={_fmt(v)}"
                     for k, v in values.items()) or "base"


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


# ---------------------------------------------------------------------------- one run

def flatten_summary(summary: dict) -> dict:
    """The scalar columns of a run's ``summary.json``.

    Every metric of ``summary['metrics']`` (per-agent lists as ``name[i]``, nested
    lists as ``name[i][j]``), ``switches`` (their count), ``time_in_tube_s[i]``, and
    the solver's fallback and projection counts. Timing other than the run's wall
    time is left out, so two runs of one case and seed give identical rows.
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

    for k, v in summary.get("metrics", {}).items():
        put(k, v)
    out["switches"] = len(summary.get("switches", []))
    put("time_in_tube_s", summary.get("time_in_tube_s", []))
    solver = summary.get("solver") or {}
    for k in ("fallbacks", "tube_inputs_projected"):
        if k in solver:
            out[f"solver.{k}"] = solver[k]
    return out


def run_task(task: dict) -> dict:
    """Run one task of :func:`expand` and return its result row; never raises.

    A run that raises gives a row with status ``failed`` and the error's text; a
    ``keep_traces`` directory in the task gets the run's ``trace.npz`` and
    ``summary.json`` under the run's key.
    """
    from .run import simulate_scenario
    from .scenario import load_scenario

    row: dict[str, Any] = {"key": task["key"], "case": task["case"], "seed": task["seed"]}
    row.update(task["values"])
    wall, cpu = time.perf_counter(), time.process_time()

    def times():
        # CPU time is what a run costs even on a machine shared with other work.
        return {"wall_time_s": time.perf_counter() - wall, "cpu_time_s": time.process_time() - cpu}

    try:
        sc = load_scenario(task["base"], task["overrides"])
        trace, summary, _ = simulate_scenario(sc, controller=None)
    except Exception as exc:  # noqa: BLE001 - a sweep records every failure and goes on
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}", **times())
        return row
    row.update(times())
    return _finish_row(row, task, trace, summary)


def _finish_row(row: dict, task: dict, trace, summary: dict) -> dict:
    row.update(status=summary.get("status", "ok"), error=summary.get("error", ""))
    row.update(flatten_summary(summary))
    if task.get("keep_traces"):
        d = Path(task["keep_traces"]) / task["key"]
        d.mkdir(parents=True, exist_ok=True)
        trace.save_npz(d / "trace.npz")
        (d / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return row


def run_batch(batch: list[dict]) -> list[dict]:
    """Run tasks of one case that differ only in their seed, as one fleet of independent
    copies (:func:`studies.run.simulate_seeds`, each copy equal to its own run to 1e-9);
    one row per task, ``wall_time_s`` and ``cpu_time_s`` the batch's shares. A batch of
    one, or one whose fleet run fails or cannot be built, runs its tasks one by one
    (so a failure is the failing seed's alone)."""
    if len(batch) == 1:
        return [run_task(batch[0])]
    from .run import simulate_seeds
    from .scenario import load_scenario

    wall, cpu = time.perf_counter(), time.process_time()
    try:
        sc = load_scenario(batch[0]["base"], batch[0]["overrides"])
        runs, _ = simulate_seeds(sc, [t["seed"] for t in batch])
    except Exception:  # noqa: BLE001 - e.g. a sensing range: the runs go one by one
        return [run_task(t) for t in batch]
    if any(s.get("status") == "failed" for _, s in runs):
        return [run_task(t) for t in batch]
    share = {"wall_time_s": (time.perf_counter() - wall) / len(batch),
             "cpu_time_s": (time.process_time() - cpu) / len(batch)}
    rows = []
    for t, (trace, summary) in zip(batch, runs, strict=True):
        row = {"key": t["key"], "case": t["case"], "seed": t["seed"], **t["values"], **share}
        rows.append(_finish_row(row, t, trace, summary))
    return rows


def batches(tasks: list[dict], size: int) -> list[list[dict]]:
    """Tasks grouped by case into batches of up to ``size`` seeds (1: no batching)."""
    out: list[list[dict]] = []
    for t in tasks:
        if out and len(out[-1]) < size and out[-1][0]["case"] == t["case"]:
            out[-1].append(t)
        else:
            out.append([t])
    return out


# ---------------------------------------------------------------------------- executors

def _worker_init() -> None:
    """Pool worker: ignore Ctrl-C (the parent stops the pool) and import once."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from . import run  # noqa: F401
    from . import builder  # noqa: F401 - the heavy imports, once per worker


@contextlib.contextmanager
def _single_threaded_blas():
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


@contextlib.contextmanager
def local_pool(tasks: list[list[dict]], workers: int) -> Iterator[Iterator[list[dict]]]:
    """Rows of each batch of ``tasks`` as it finishes, from a pool of long-lived worker
    processes."""
    import multiprocessing as mp

    with _single_threaded_blas():
        pool = mp.get_context("spawn").Pool(workers, initializer=_worker_init)
    try:
        yield pool.imap_unordered(run_batch, tasks, chunksize=1)
    finally:
        pool.terminate()
        pool.join()


@contextlib.contextmanager
def dask_pool(tasks: list[list[dict]], address: str, workers: int
              ) -> Iterator[Iterator[list[dict]]]:
    """Rows of each batch of ``tasks`` as it finishes, from a Dask distributed cluster.

    ``address`` is a scheduler address or ``"local"`` for a ``LocalCluster`` of
    ``workers`` single-threaded processes (no dashboard).
    """
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ParameterError(f"`--dask` needs dask.distributed: {_HINT}") from None
    cluster = client = None
    try:
        with _single_threaded_blas():
            if address == "local":
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                       processes=True, dashboard_address=None)
            try:
                client = Client(cluster if cluster is not None else address, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise ParameterError(f"`--dask` could not connect to the scheduler at "
                                     f"{address!r}: {exc}") from None
        # A lambda travels by value, so the probe reaches workers that lack hycosim.
        probe = client.run(lambda: __import__("importlib.util").util.find_spec("studies.sweep")
                           is not None)
        missing = [w for w, ok in probe.items() if not ok]
        if missing:
            raise ParameterError(f"`--dask` {address!r}: workers {', '.join(missing)} cannot "
                                 f"import studies.sweep; install hycosim (this version) on "
                                 f"them.")
        futures = client.map(run_batch, tasks, pure=False)
        index = {f.key: b for f, b in zip(futures, tasks)}

        def rows():
            for fut in as_completed(futures):
                try:
                    yield fut.result()
                except Exception as exc:  # noqa: BLE001 - a lost worker fails its runs only
                    yield [{"key": t["key"], "case": t["case"], "seed": t["seed"],
                            **t["values"], "status": "failed",
                            "error": f"{type(exc).__name__}: {exc}"} for t in index[fut.key]]

        yield rows()
    finally:
        if client is not None:
            client.close()  # releases (and so cancels) the runs not yet finished
        if cluster is not None:
            cluster.close()


# ---------------------------------------------------------------------------- the store

class RowStore:
    """``runs.jsonl``: one JSON line appended (and fsynced) per finished run.

    A torn last line (a writer killed mid-write) is dropped when the store is
    opened, so every row read back is whole. One writer per directory: the
    store holds an exclusive lock on ``.lock`` while open.
    """

    def __init__(self, out: Path):
        from filelock import FileLock, Timeout  # flock or msvcrt: any OS

        self.path = out / "runs.jsonl"
        self._lock = FileLock(out / ".lock", timeout=0)  # held while the store is open
        try:
            self._lock.acquire()
        except Timeout:
            raise ParameterError(f"`--out` {str(out)!r} is in use by another sweep.") from None
        rows, good = self.read()
        if self.path.is_file() and good != self.path.stat().st_size:
            with open(self.path, "r+b") as fh:
                fh.truncate(good)
        self.rows = rows
        self._fh = open(self.path, "ab", buffering=0)  # noqa: SIM115 - appended to per run

    def read(self) -> tuple[list[dict], int]:
        """The whole rows in the file and the byte length they take."""
        rows: list[dict] = []
        good = 0
        if self.path.is_file():
            for line in self.path.read_bytes().splitlines(keepends=True):
                try:
                    if not line.endswith(b"\n"):
                        raise ValueError("torn line")
                    rows.append(json.loads(line))
                except ValueError:
                    break
                good += len(line)
        return rows, good

    def append(self, row: dict) -> None:
        # One unbuffered write of the whole line: a Ctrl-C lands before or after it.
        self._fh.write((json.dumps(row) + "\n").encode())
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()
        self._lock.release()


def _columns(rows: list[dict], varied: list[str]) -> list[str]:
    first = ["case", "seed", "status", *varied, "wall_time_s", "cpu_time_s"]
    rest = []
    for r in rows:
        for k in r:
            if k not in first and k not in rest and k not in ("error", "key"):
                rest.append(k)
    return [*first, *rest, "error", "key"]


def _cell(v):
    """A table cell: lists (a varied vector key) as JSON text."""
    return json.dumps(v) if isinstance(v, (list, dict)) else v


def _atomic(path: Path, write: Callable[[Path], None]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    write(tmp)
    os.replace(tmp, path)


def write_tables(out: Path, rows: list[dict], varied: list[str]) -> list[Path]:
    """``runs.csv`` and, with pyarrow, ``runs.parquet``, each replaced atomically."""
    cols = _columns(rows, varied)
    table = [{c: _cell(r.get(c)) for c in cols} for r in rows]

    def write_csv(p):
        with open(p, "w", newline="") as fh:
            w = csv.DictWriter(fh, cols)
            w.writeheader()
            w.writerows(table)

    _atomic(out / "runs.csv", write_csv)
    written = [out / "runs.csv"]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return written
    arrays = {}
    for c in cols:
        vals = [r[c] for r in table]
        kinds = {type(v) for v in vals if v is not None}
        if kinds <= {int, float} and float in kinds:
            vals = [None if v is None else float(v) for v in vals]
        elif len(kinds) > 1:
            vals = [None if v is None else str(v) for v in vals]
        arrays[c] = pa.array(vals)
    _atomic(out / "runs.parquet", lambda p: pq.write_table(pa.table(arrays), p))
    return [*written, out / "runs.parquet"]


# ---------------------------------------------------------------------------- aggregation

def _stats(values: list[float]) -> dict:
    import numpy as np
    from scipy import stats

    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    out = {"n": int(x.size), "nonfinite": len(values) - int(x.size)}
    if x.size == 0:
        return out
    mean = float(np.mean(x))
    if x.size > 1:
        sd = float(np.std(x, ddof=1))
        half = float(stats.t.ppf(0.975, x.size - 1) * sd / math.sqrt(x.size))
    else:
        sd, half = float("nan"), float("nan")
    out.update(mean=mean, std=sd, ci95=[mean - half, mean + half], min=float(np.min(x)),
               max=float(np.max(x)))
    return out


def metric_columns(rows: list[dict], metrics: Iterable[str]) -> dict[str, list[str]]:
    """Each aggregated quantity -> the row columns it is made of.

    A metric that is a column stands for itself; a per-agent metric ``name`` for
    each column ``name[...]`` and for ``max(name)``, the worst agent.
    """
    cols: list[str] = []
    for r in rows:
        cols.extend(k for k in r if k not in cols)
    out: dict[str, list[str]] = {}
    for m in metrics:
        if m in cols:
            out[m] = [m]
            continue
        family = [c for c in cols if c.startswith(m + "[")]
        for c in family:
            out[c] = [c]
        if family:
            out[f"max({m})"] = family
    return out


def _value(row: dict, cols: list[str]):
    vals = [row.get(c) for c in cols]
    vals = [v for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool)]
    return max(vals) if len(vals) == len(cols) else None


def aggregate(cases: list[dict], rows: list[dict], metrics: list[str]) -> list[dict]:
    """Per case: status counts, violations, losses of control and metric statistics.

    The statistics (mean, sample std, 95 % confidence interval of the mean from
    the t distribution, min, max) are over the runs that produced a summary (ok
    and lost-control); failed runs only count.
    """
    qty = metric_columns(rows, metrics)
    out = []
    for case in cases:
        mine = [r for r in rows if r["case"] == case["index"]]
        done = [r for r in mine if r["status"] in ("ok", "lost-control")]
        viol = [r.get("constraint_violations") or 0 for r in done]
        out.append({"case": case["index"], "label": case["label"], "values": case["values"],
                    "runs": len(mine),
                    "status": {s: sum(r["status"] == s for r in mine) for s in STATUSES},
                    "runs_with_violations": sum(v > 0 for v in viol),
                    "constraint_violations": int(sum(viol)),
                    "lost_control": sum(r["status"] == "lost-control" for r in mine),
                    "failed": sum(r["status"] == "failed" for r in mine),
                    "errors": sorted({r["error"] for r in mine if r["status"] == "failed"})[:5],
                    "metrics": {q: _stats([_value(r, c) for r in done])
                                for q, c in qty.items()}})
    return out


# ---------------------------------------------------------------------------- figures

def _figure_metrics(metrics: list[str], qty: dict[str, list[str]]) -> list[str]:
    """One quantity per requested metric: itself, or the worst agent of a family."""
    return [m if m in qty else f"max({m})" for m in metrics
            if m in qty or f"max({m})" in qty]


def _log_if_wide(ax, values: list[float]) -> bool:
    """A log axis when positive values span more than two decades (a lost run among
    good ones would otherwise flatten them)."""
    v = [x for x in values if math.isfinite(x)]
    if v and min(v) > 0 and max(v) / min(v) > 100:
        ax.set_yscale("log")
        return True
    return False


def _title(q: str) -> str:
    return f"{q[4:-1]} (worst agent)" if q.startswith("max(") else q


def _panels(plt, n: int, extra=(0.0, 0.0)):
    ncol = min(3, n)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol + extra[0], 3.4 * nrow + extra[1]),
                             squeeze=False)
    for ax in axes.flat[n:]:
        ax.axis("off")
    return fig, axes.flat[:n]


def _save(plt, fig, title: str, path: Path) -> Path:
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _distribution_panel(ax, q: str, cases: list[dict], data: list[list[float]], wide: bool):
    """A histogram for one case, else a box per case."""
    import numpy as np
    from matplotlib.ticker import MaxNLocator

    if len(cases) == 1:
        d = np.asarray(data[0], float)
        bins: Any = min(40, max(5, d.size // 10))
        if d.size and np.all(d == np.round(d)) and np.ptp(d) < 80:  # counts: one bar each
            bins = np.arange(d.min() - 0.5, d.max() + 1.5)
        ax.hist(d, bins=bins, color="tab:blue", alpha=0.8)
        if isinstance(bins, int):
            ax.xaxis.set_major_locator(MaxNLocator(5))
            ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        elif np.ptp(d) <= 10:
            ax.set_xticks(np.arange(d.min(), d.max() + 1))
        else:
            ax.xaxis.set_major_locator(MaxNLocator(6, integer=True))
        ax.set_ylabel("runs")
        ax.set_xlabel(_title(q))
    else:
        keep = [i for i, d in enumerate(data) if d]
        ax.boxplot([data[i] for i in keep], showmeans=True)
        _log_if_wide(ax, [v for d in data for v in d])
        ax.set_xticks(range(1, len(keep) + 1),
                      [cases[i]["label"].replace(", ", "\n") for i in keep],
                      rotation=45 if wide else 0, ha="right" if wide else "center", fontsize=7)
    ax.set_title(_title(q), fontsize=9)
    ax.grid(alpha=0.3)


def _against_panel(ax, q: str, p: str, agg: list[dict], varied: list[str], levels: list[str],
                   numeric: bool, legend: bool) -> None:
    """Mean of ``q`` against parameter ``p``, one series per value of the other keys."""
    import numpy as np

    log = _log_if_wide(ax, [a["metrics"][q]["mean"] for a in agg if a["metrics"][q].get("n")])
    groups: dict[str, list[dict]] = {}
    for a in agg:
        g = ", ".join(f"{k.split('.')[-1]}={_fmt(a['values'].get(k))}" for k in varied if k != p)
        groups.setdefault(g, []).append(a)
    for gi, (g, members) in enumerate(groups.items()):
        members = [m for m in members if m["metrics"][q].get("n")]
        if not members:
            continue
        xs = [m["values"][p] for m in members]
        x = np.array(xs, float) if numeric else \
            np.array([levels.index(json.dumps(v)) for v in xs], float)
        order = np.argsort(x)
        st = [members[i]["metrics"][q] for i in order]
        mean = np.array([s["mean"] for s in st])
        lo = np.array([s["ci95"][0] for s in st])
        hi = np.array([s["ci95"][1] for s in st])
        ok = np.isfinite(lo) & np.isfinite(hi) & ((lo > 0) | (not log))
        c = f"C{gi}"
        if numeric:
            ax.plot(x[order], mean, "o-", color=c, label=g or "mean", lw=1.2, ms=4)
            ax.fill_between(x[order][ok], lo[ok], hi[ok], color=c, alpha=0.2, lw=0)
        else:  # categories: no line between them, the groups side by side
            xg = x[order] + 0.08 * (gi - (len(groups) - 1) / 2)
            err = np.where(ok, [mean - lo, hi - mean], 0.0)
            ax.errorbar(xg, mean, yerr=err, fmt="o", color=c, label=g or "mean", ms=4,
                        capsize=3)
    if not numeric:
        ax.set_xticks(range(len(levels)), [_fmt(json.loads(v)) for v in levels])
        ax.set_xlim(-0.5, len(levels) - 0.5)
    ax.set_xlabel(p)
    ax.set_title(_title(q), fontsize=9)
    ax.grid(alpha=0.3)
    if legend and len(groups) > 1:
        ax.legend(fontsize=7)


def sweep_figures(out: Path, cases: list[dict], rows: list[dict], agg: list[dict],
                  metrics: list[str], varied: list[str]) -> list[Path]:
    """``distributions.png`` (per case) and ``vs_KEY.png`` (each metric against each
    swept key, mean and 95 % confidence band); returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    qty = metric_columns(rows, metrics)
    shown = _figure_metrics(metrics, qty)
    if not shown or not rows:
        return []
    out.mkdir(parents=True, exist_ok=True)
    # rotate the case labels when they would not fit side by side
    wide = len(cases) * max(len(x) for c in cases for x in c["label"].split(", ")) > 60
    fig, axes = _panels(plt, len(shown), (1.5, 1.0) if wide else (0.0, 0.0))
    for ax, q in zip(axes, shown):
        data = [[v for r in rows if r["case"] == c["index"]
                 and r["status"] in ("ok", "lost-control")
                 and (v := _value(r, qty[q])) is not None and math.isfinite(v)]
                for c in cases]
        _distribution_panel(ax, q, cases, data, wide)
    n = sum(a["runs"] for a in agg)
    files = [_save(plt, fig, f"Distributions per case ({n} runs; box: quartiles, triangle: "
                   f"mean)" if len(cases) > 1 else f"Distributions over {n} runs",
                   out / "distributions.png")]
    for p in varied:
        levels = list(dict.fromkeys(json.dumps(c["values"].get(p)) for c in cases))
        if len(levels) < 2:
            continue
        numeric = all(isinstance(json.loads(v), (int, float)) for v in levels)
        fig, axes = _panels(plt, len(shown))
        for i, (ax, q) in enumerate(zip(axes, shown)):
            _against_panel(ax, q, p, agg, varied, levels, numeric, legend=i == 0)
        files.append(_save(plt, fig, f"Metrics against {p}: mean and 95 % confidence "
                           f"{'band' if numeric else 'interval'} over seeds",
                           out / f"vs_{re.sub(r'[^A-Za-z0-9_.-]+', '_', p)}.png"))
    return files


# ---------------------------------------------------------------------------- report

def _num(v) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.4g}"


_STATS_NOTE = ("Metrics: mean [95 % confidence interval of the mean, t distribution] (min - max) "
               "over the runs that finished with a summary (ok or lost control).")
_TABLES_NOTE = ("Per-agent columns, and every run, are in `runs.csv` / `runs.parquet`; all "
                "statistics in `sweep.json`.")


def write_report(out: Path, spec: dict, result: SweepResult, figures: list[Path]) -> None:
    agg = result.aggregates
    state = "complete" if result.complete else "INCOMPLETE: run it again with --resume"
    head = (f"Base scenario `{spec['base']}`; {len(result.cases)} case(s), {result.total} runs; "
            f"{result.done} finished ({state}); executor {result.executor}; wall time of this "
            f"invocation {result.wall_time_s:.1f} s; CPU time of the finished runs "
            f"{result.cpu_time_s:.1f} s ({result.cpu_time_s / max(result.done, 1):.2f} s a run).")
    lines = [f"# Sweep `{spec['name']}`", "", head, ""]
    if spec["set"]:
        lines += ["Fixed for every run: " + ", ".join(f"`{k}` = {v!r}"
                                                      for k, v in spec["set"].items()) + ".", ""]
    lines += ["| case | runs | ok | lost control | failed | runs with violations | violations |",
              "|---|---|---|---|---|---|---|"]
    for a in agg:
        lines.append(f"| {a['case']}: {a['label']} | {a['runs']} | {a['status']['ok']} | "
                     f"{a['lost_control']} | {a['failed']} | {a['runs_with_violations']} | "
                     f"{a['constraint_violations']} |")
    lines += ["", _STATS_NOTE, ""]
    qty = list(agg[0]["metrics"]) if agg else []
    shown = [q for q in qty if "[" not in q] or qty
    lines += ["| case | " + " | ".join(f"`{q}`" for q in shown) + " |",
              "|---|" + "---|" * len(shown)]
    for a in agg:
        cells = []
        for q in shown:
            s = a["metrics"][q]
            cells.append("-" if not s.get("n") else
                         f"{_num(s['mean'])} [{_num(s['ci95'][0])}, {_num(s['ci95'][1])}] "
                         f"({_num(s['min'])} - {_num(s['max'])})")
        lines.append(f"| {a['case']}: {a['label']} | " + " | ".join(cells) + " |")
    missing = [m for m in spec["metrics"] if m not in qty and f"max({m})" not in qty]
    if missing and result.rows:
        lines += ["", f"Metrics in the spec that no run reported: {', '.join(missing)}."]
    errors = [(a["label"], e) for a in agg for e in a["errors"]]
    if errors:
        lines += ["", "Errors of failed runs (up to 5 distinct ones per case):", ""]
        lines += [f"- {lbl}: `{' '.join(e.split())}`" for lbl, e in errors]
    if figures:
        lines += ["", "## Figures", ""] + [f"![{f.stem}](figures/{f.name})" for f in figures]
    lines += ["", _TABLES_NOTE, ""]
    _atomic(out / "REPORT.md", lambda p: p.write_text("\n".join(lines)))


# ---------------------------------------------------------------------------- the sweep

class SweepResult:
    """What :func:`run_sweep` did: rows (current tasks only, in case and seed order),
    aggregates, counts and the wall time of this invocation."""

    def __init__(self, cases, rows, aggregates, total, done, wall_time_s, executor,
                 interrupted):
        self.cases, self.rows, self.aggregates = cases, rows, aggregates
        self.total, self.done, self.wall_time_s = total, done, wall_time_s
        self.executor, self.interrupted = executor, interrupted

    @property
    def cpu_time_s(self) -> float:
        """CPU seconds of the finished runs: their cost, however busy the machine was."""
        return float(sum(r.get("cpu_time_s") or 0.0 for r in self.rows))

    @property
    def complete(self) -> bool:
        return self.done == self.total


class _Progress:
    """A bar with ETA on a terminal; otherwise one line per finished run."""

    def __init__(self, total: int, done: int, todo: int, stream, tty: bool):
        self.total, self.done, self.todo, self.stream, self.tty = total, done, todo, stream, tty
        self.new, self.t0 = 0, time.perf_counter()

    def update(self, row: dict) -> None:
        self.done += 1
        self.new += 1
        el = time.perf_counter() - self.t0
        eta = el / self.new * (self.todo - self.new)
        if self.tty:
            w = 30
            k = int(w * self.done / self.total)
            self.stream.write(f"\r[{'#' * k}{'.' * (w - k)}] {self.done}/{self.total} "
                              f"elapsed {_hms(el)} ETA {_hms(eta)} ")
            if self.new == self.todo:
                self.stream.write("\n")
        else:
            self.stream.write(f"[{self.done}/{self.total}] case {row['case']} seed "
                              f"{row['seed']}: {row['status']} in "
                              f"{row.get('wall_time_s', float('nan')):.2f} s; ETA {_hms(eta)}\n")
        self.stream.flush()


def _hms(s: float) -> str:
    s = round(s)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def run_sweep(spec: str | Path | dict, out: str | Path, *, workers: int | None = None,
              dask: str | None = None, resume: bool = False, keep_traces: bool = False,
              figures: bool = True, progress: bool | None = None,
              executor: Callable | None = None, batch: int = 1) -> SweepResult:
    """Run a sweep; write the row store, the tables, ``sweep.json``, ``REPORT.md``, figures.

    Parameters
    ----------
    spec : path or dict
        The sweep spec (see the module docstring).
    out : path
        Output directory; it must not already hold runs unless ``resume``.
    workers : int, optional
        Worker processes (default: the machine's CPU count; for ``dask="local"``, 2).
    dask : str, optional
        A Dask scheduler address, or ``"local"`` for a ``LocalCluster``.
    resume : bool
        Skip the runs already in ``out`` (by key), run the rest.
    keep_traces : bool
        Save each run's ``trace.npz`` and ``summary.json`` in ``out/traces/KEY/``.
    progress : bool, optional
        Report progress on stderr: a bar with ETA when stderr is a terminal, else
        one line per finished run; ``False`` for silence.
    executor : callable, optional
        ``executor(batches)`` returning a context manager that yields, as they
        finish, the row lists of :func:`run_batch` for the batches of
        :func:`batches`; replaces the pool (e.g. an in-process ``map`` for debugging).
    batch : int
        Seeds of one case run together as one fleet of independent copies (see
        :func:`run_batch`); 1 runs every seed on its own.

    Returns
    -------
    SweepResult
        ``interrupted`` is True when Ctrl-C stopped it; the finished rows are kept.
    """
    spec = load_spec(spec)
    cases, tasks = expand(spec)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    store = RowStore(out)
    t0 = time.perf_counter()
    interrupted = False
    try:
        if store.rows and not resume:
            raise ParameterError(f"`--out` {str(out)!r} already holds {len(store.rows)} runs "
                                 f"of a sweep; pass --resume to finish it or choose another "
                                 f"--out.")
        finished = {r["key"] for r in store.rows if r.get("status") != "interrupted"}
        todo = [t for t in tasks if t["key"] not in finished]
        if keep_traces:
            for t in todo:
                t["keep_traces"] = str(out / "traces")
        if dask:
            n = workers or 2
            label = f"dask LocalCluster, {n} workers" if dask == "local" else f"dask {dask}"
            make = executor or (lambda ts: dask_pool(ts, dask, n))
        else:
            n = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
            label = f"local pool, {n} workers"
            make = executor or (lambda ts: local_pool(ts, n))
        _atomic(out / "spec.json", lambda p: p.write_text(json.dumps(spec, indent=2)))
        bar = None if progress is False else _Progress(
            len(tasks), len(tasks) - len(todo), len(todo), sys.stderr, sys.stderr.isatty())
        if todo:
            try:
                with make(batches(todo, batch)) as results:
                    for row in (r for rows in results for r in rows):
                        if row.get("status") == "interrupted":
                            raise KeyboardInterrupt
                        store.append(row)
                        if bar:
                            bar.update(row)
            except KeyboardInterrupt:
                interrupted = True
                if bar and bar.tty:
                    sys.stderr.write("\n")
        wall = time.perf_counter() - t0
        # The tables come from the file, so they hold exactly the rows the store holds.
        latest = {r["key"]: r for r in store.read()[0] if r.get("status") != "interrupted"}
        rows = [latest[t["key"]] for t in tasks if t["key"] in latest]
        result = SweepResult(cases, rows, aggregate(cases, rows, spec["metrics"]), len(tasks),
                             len(rows), wall, label, interrupted)
        varied = list(dict.fromkeys(k for c in cases for k in c["values"]))
        write_tables(out, rows, varied)
        figs = sweep_figures(out / "figures", cases, rows, result.aggregates, spec["metrics"],
                             varied) if figures and rows else []
        doc = {"name": spec["name"], "base": spec["base"], "spec": spec, "runs": len(tasks),
               "finished": len(rows), "complete": result.complete, "interrupted": interrupted,
               "executor": label, "wall_time_s": wall,
               "cpu_time_s": result.cpu_time_s,
               "status": {s: sum(r["status"] == s for r in rows) for s in STATUSES},
               "cases": result.aggregates}
        _atomic(out / "sweep.json", lambda p: p.write_text(json.dumps(doc, indent=2)))
        write_report(out, spec, result, figs)
    finally:
        store.close()
    return result


# ---------------------------------------------------------------------------- the CLI

def register(sub) -> None:
    p = sub.add_parser("sweep", help="run a sweep or Monte Carlo of a scenario",
                       description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("spec", help=f"built-in sweep ({', '.join(builtin_sweeps())}) or a spec "
                   f"file (.toml): base, seeds, [set], [vary], cases, metrics")
    p.add_argument("--out", help="output directory (default: sweeps/SPEC-NAME)")
    p.add_argument("--workers", type=int, help="worker processes (default: CPU count; "
                   "with --dask local: 2)")
    p.add_argument("--dask", metavar="ADDRESS|local", help="run on a Dask scheduler at "
                   "ADDRESS, or on a LocalCluster started here ('local')")
    p.add_argument("--resume", action="store_true", help="skip the runs already in --out")
    p.add_argument("--keep-traces", action="store_true", help="save every run's trace.npz "
                   "and summary.json under --out/traces/")
    p.add_argument("--batch", type=int, default=1, metavar="N",
                   help="run up to N seeds of a case at once, as one fleet of independent "
                        "copies (each equal to its own run; default 1)")
    p.add_argument("--no-figures", action="store_true")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"`--workers` must be an int >= 1; got {args.workers}.")
    if args.batch < 1:
        raise ParameterError(f"`--batch` must be an int >= 1; got {args.batch}.")
    spec = load_spec(args.spec)
    out = Path(args.out or Path("sweeps") / spec["name"])
    res = run_sweep(args.spec, out, workers=args.workers, dask=args.dask, resume=args.resume,
                    keep_traces=args.keep_traces, figures=not args.no_figures,
                    batch=args.batch)
    st = {s: sum(r["status"] == s for r in res.rows) for s in STATUSES}
    viol = sum(a["constraint_violations"] for a in res.aggregates)
    print(f"{spec['name']}: {res.done}/{res.total} runs ({st['ok']} ok, {st['lost-control']} "
          f"lost control, {st['failed']} failed), {viol} constraint violations, "
          f"{res.wall_time_s:.1f} s on {res.executor} (CPU time of the runs "
          f"{res.cpu_time_s:.1f} s)\nwritten to {out}")
    if res.interrupted:
        print(f"interrupted: {res.total - res.done} runs left; run it again with --resume",
              file=sys.stderr)
        return 130
    return 0
