"""``hycosim sweep``: many runs of one scenario over seeds and parameters.

A sweep spec is a TOML file::

    base = "paper-noise"                 # built-in name or a scenario file
    seeds = { start = 1, stop = 1000 }   # inclusive; or a list: seeds = [1, 2, 3]
    [set]                                # optional; scenario keys fixed for every run
    duration = 10.0
    [vary]                               # optional; scenario keys, a grid over the lists
    "controller.hybrid.eps" = [0.0005, 0.0007, 0.001]
    "controller.kind" = ["hybrid", "mpc"]

Optional top-level keys: ``name`` (default: the spec file's stem; a plain
folder name, as the default output is ``sweeps/NAME``), ``cases`` (an array of
tables, each a case of scenario keys; with ``[vary]`` too, every case runs on
every grid point), ``metrics`` (the metric names to aggregate and draw; a
per-agent metric stands for its columns ``name[i]`` and their worst agent
``max(name)``) and ``timeout`` (the wall-clock limit of one run, s).

``base`` may also be your own model (:mod:`studies.model`: a ``.py`` file with
``build(params)``, an ``.fmu``, an ``.ssp`` / ``.ssd``, or a model file): the keys
are then its parameters (``k``, ``B.mu``) and run keys (``dt``, ``duration``), and
the metrics its own (by default every one its runs report); docs/own_model.md.

Keys are the dotted scenario keys of ``hycosim run``'s scenario files
(``controller.hybrid.eps``, ``formation.k2``, ``disturbance.noise_sigma``...).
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
hash of its loaded scenario, the contents of the files it reads and its seed;
``--resume`` skips the runs already stored, so an interrupted sweep finishes
with every run exactly once. Runs go to a supervised local pool
(:mod:`studies.sweep.pool`: a worker's death or a run past its limit fails
those runs only) or to Dask. The specs in ``studies/sweeps/`` run by name
(``hycosim sweep eps``).

Modules: :mod:`~studies.sweep.spec` (reading and expanding a spec),
:mod:`~studies.sweep.execute` (runs, batches, the Dask pool, :func:`run_sweep`),
:mod:`~studies.sweep.pool` (the local pool), :mod:`~studies.sweep.store` (the row
store and tables), :mod:`~studies.sweep.report` (aggregates, figures, report),
:mod:`~studies.sweep.cli` (the command).
"""

from __future__ import annotations

# The package's public names, importable from ``studies.sweep`` as before the split.
from .cli import register  # noqa: F401
from .execute import (  # noqa: F401
    SweepResult,
    batches,
    dask_pool,
    flatten_summary,
    local_pool,
    run_batch,
    run_sweep,
    run_task,
)
from .pool import SharedPool, StopRequest  # noqa: F401
from .report import aggregate, metric_columns, sweep_figures, write_report  # noqa: F401
from .spec import DEFAULT_METRICS, STATUSES, SWEEP_DIR, builtin_sweeps, expand, load_spec  # noqa: F401
from .store import RowStore, write_tables  # noqa: F401

__all__ = [
    "SharedPool",
    "StopRequest",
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
