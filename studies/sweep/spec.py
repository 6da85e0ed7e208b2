"""Sweep specs: reading and checking a spec, and expanding it into cases and runs."""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from pathlib import Path

from hycosim.automaton.exceptions import ParameterError, did_you_mean

_SPEC_KEYS = ("name", "base", "seeds", "set", "vary", "cases", "metrics", "timeout")
#: The largest seed: a seed is an int64 column of the Parquet table.
MAX_SEED = 2**63 - 1
#: The most runs (cases x seeds) a sweep takes unless asked for more (``--max-runs``):
#: its tasks are held in memory (about a kilobyte each) and every run costs seconds.
MAX_RUNS = 100_000
#: CPU microseconds of one agent-step of a sweep's run, for the estimate of a refused sweep
#: (the study's frontier runs: 1.8 batched, see studies/paper/runs.py COST_US).
_US_PER_AGENT_STEP = 2.0
DEFAULT_METRICS = ("formation_rms_error_m", "rms_position_error_m", "rms_attitude_error_rad",
                   "inter_agent_distance_cv", "constraint_violations", "switches")
#: Statuses of a run (D17); an interrupted run is not a finished run.
STATUSES = ("ok", "lost-control", "lost-formation", "failed", "interrupted")
_HINT = "pip install 'hycosim[sweep]'"


SWEEP_DIR = Path(__file__).parent.parent / "sweeps"


def builtin_sweeps() -> list[str]:
    """The sweep specs shipped in ``studies/sweeps/`` (``hycosim sweep NAME``)."""
    return sorted(p.stem for p in SWEEP_DIR.glob("*.toml"))


def _flat(table: dict, prefix: str = "") -> dict:
    """TOML's bare dotted keys nest (``controller.eps = 1`` is a table); flatten them back,
    but for the scenario keys whose value is a table (kept whole: the schema's
    :data:`~studies.scenario.TABLE_KEYS`)."""
    from ..scenario import TABLE_KEYS

    out = {}
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict) and key not in TABLE_KEYS:
            out.update(_flat(v, key))
        else:
            out[key] = v
    return out


def _seeds(value, max_runs: int = MAX_RUNS) -> list[int]:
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
        span = range(value["start"], value["stop"] + 1, step)
        if len(span) > max_runs:  # counted before the list is made
            raise ParameterError(f"spec key `seeds` = {value!r} means {len(span):.4g} seeds, "
                                 f"more runs than the limit of {max_runs} (--max-runs); "
                                 f"narrow it or raise the limit.")
        seeds = list(span)
    else:
        raise ParameterError(f"spec key `seeds` must be a list of ints or a table "
                             f"{{start, stop[, step]}}; got {value!r}.")
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise ParameterError(f"spec key `seeds` must hold at least one int; got {value!r}.")
    bad = [s for s in seeds if not 0 <= s <= MAX_SEED]
    if bad:
        raise ParameterError(f"spec key `seeds` must be ints in [0, 2**63 - 1]; got {bad[0]}.")
    if len(set(seeds)) != len(seeds):
        raise ParameterError(f"spec key `seeds` must not repeat a seed; got {value!r}.")
    return seeds


def load_spec(spec: str | Path | dict, max_runs: int = MAX_RUNS) -> dict:
    """Read and check a sweep spec (a TOML file or an already parsed dict); one of more
    than ``max_runs`` runs (cases x seeds) is refused with the estimate of its work
    before anything is expanded.

    Returns
    -------
    dict
        ``name``, ``base`` (resolved: a built-in name or a path), ``model`` (whether
        ``base`` is a model of :mod:`studies.model` rather than a scenario), ``seeds``
        (list), ``set`` (dict), ``grid`` (dict key -> list), ``cases`` (list of dicts)
        and ``metrics`` (list; None for a model without ``metrics``: every metric its
        runs report). The keys are not checked here: :func:`expand` loads every case
        against the scenario schema or the model.
    """
    from ..scenario import builtin_scenarios, read_toml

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
        data = read_toml(path, "`spec` file", hex_byte=True)
        where, name = path.parent, path.stem
    for k in data:
        if k not in _SPEC_KEYS:
            raise ParameterError(f"unknown spec key `{k}`{did_you_mean(k, _SPEC_KEYS)}; "
                                 f"allowed: {', '.join(_SPEC_KEYS)}.")
    base = data.get("base")
    if not isinstance(base, str) or not base:
        raise ParameterError(f"spec key `base` must name a built-in scenario "
                             f"({', '.join(builtin_scenarios())}), a scenario file or a "
                             f"model (.py, .fmu, .ssp, .ssd); got {base!r}.")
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
    from ..model import is_model

    model = is_model(base)
    # a model's metrics are its own: by default every one its runs report (None here)
    metrics = data.get("metrics", None if model else list(DEFAULT_METRICS))
    if metrics is not None and (not isinstance(metrics, list) or not metrics
                                or not all(isinstance(m, str) for m in metrics)):
        raise ParameterError(f"spec key `metrics` must be a non-empty list of metric names; "
                             f"got {metrics!r}.")
    name = data.get("name", name)
    # the default output folder is sweeps/NAME: a name must not lead out of it
    if not isinstance(name, str) or not name.strip() or name in (".", "..") \
            or any(c in name for c in "/\\\0:") or name.startswith("."):
        raise ParameterError(f"spec key `name` must be a plain folder name (no '/', '\\', ':' "
                             f"or leading '.'); got {name!r}.")
    timeout = data.get("timeout")
    if timeout is not None and (isinstance(timeout, bool) or not isinstance(timeout, (int, float))
                                or not 0 < timeout < float("inf")):
        raise ParameterError(f"spec key `timeout` (s of wall-clock time a run may take) must be "
                             f"a number > 0; got {timeout!r}.")
    seeds = _seeds(data["seeds"], max_runs) if "seeds" in data else None
    runs = len(seeds or [0]) * len(cases) * math.prod(len(v) for v in grid.values())
    if runs > max_runs:
        raise ParameterError(f"the sweep has {runs // len(seeds or [0]):.4g} cases x "
                             f"{len(seeds or [0])} seeds = {runs:.4g} runs"
                             f"{_work(base, model, fixed, runs)}; the limit is {max_runs} "
                             f"(--max-runs): vary fewer keys or seeds, or raise the limit.")
    return {"name": name, "base": base, "model": model, "seeds": seeds, "set": fixed,
            "grid": grid, "cases": cases, "metrics": metrics,
            "timeout": None if timeout is None else float(timeout)}


def _work(base: str, model: bool, fixed: dict, runs: int) -> str:
    """The estimated CPU time of ``runs`` runs of the base scenario, in words (nothing for a
    model, or a base that does not load: the expansion says why)."""
    if model:
        return ""
    from ..scenario import load_scenario

    try:
        sc = load_scenario(base, {k: v for k, v in fixed.items() if not k.startswith("fault")})
    except ParameterError:
        return ""
    agent_steps = runs * round(sc.duration / sc.dt) * sc.formation.agents
    hours = agent_steps * _US_PER_AGENT_STEP * 1e-6 / 3600
    return (f", about {hours:.3g} CPU hours ({agent_steps:.3g} agent-steps at "
            f"~{_US_PER_AGENT_STEP:g} us each)")


def _identity(sc) -> str:
    """A loaded scenario as text, without what does not change a run (the schema's
    :func:`~studies.scenario.run_identity`: not name, file or seed)."""
    from ..scenario import run_identity

    return json.dumps(run_identity(sc), sort_keys=True)


def _files(paths: list[str], memo: dict[str, str]) -> dict[str, str]:
    """The files a run reads (an FMU plant, a topology file, a model) -> their SHA-256."""
    out = {}
    for p in paths:
        if p not in memo:
            try:
                memo[p] = hashlib.sha256(Path(p).read_bytes()).hexdigest()
            except OSError:
                memo[p] = "unreadable"  # the run fails and says why; its key stays apart
        out[p] = memo[p]
    return out


def _key(identity: str, seed: int, files: dict[str, str] | None = None) -> str:
    """A run's key: the same physical run has the same key however the spec spells it,
    and another key when a file it reads has other contents."""
    text = f"{identity}\nseed={seed}"
    if files:  # (keys of runs that read no file are as they were before files counted)
        text += "\nfiles=" + json.dumps(files, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def expand(spec: dict) -> tuple[list[dict], list[dict]]:
    """The cases and the tasks (one per run) of a spec from :func:`load_spec`.

    Every case is loaded with :func:`studies.scenario.load_scenario` (a model's with
    :func:`studies.model.load_model`), so a key the scenario schema (or the model) does
    not know, or a value it refuses, raises :class:`ParameterError` naming it before any
    run starts; so does a varied key that no case's run reads
    (:func:`studies.scenario.unread_keys`: an FMU plant's key with the Python plant), whose
    cases would differ in their label only.

    Returns
    -------
    cases : list of dict
        ``index``, ``values`` (the varied keys and their values), ``label``.
    tasks : list of dict
        ``key`` (a hash of the loaded scenario, the contents of the files it reads
        and the seed), ``case``, ``seed``, ``base``, ``overrides`` (for
        ``load_scenario``), ``values``, ``files`` (path -> SHA-256 of each file a
        run reads); in case order, then seed order.
    """
    from ..model import load_model, model_files, model_identity
    from ..scenario import (
        fault_overrides,
        load_scenario,
        refuse_unread,
        scenario_files,
        unread_keys,
    )

    model = spec.get("model", False)
    # (a model may need its [set] keys to load at all: a step, say)
    base_faults: tuple = ()
    if model:
        default_seed = load_model(spec["base"], spec["set"]).seed
    else:
        base_sc = load_scenario(spec["base"])
        default_seed, base_faults = base_sc.seed, base_sc.fault
    seeds = spec["seeds"] or [default_seed]
    names = list(spec["grid"])
    cases: list[dict] = []
    tasks: list = []
    seen: dict = {}
    memo: dict[str, str] = {}
    reach: dict[str, list] = {}  # varied key -> [a case's scenario, whether any case reads it]
    for explicit in spec["cases"]:
        for point in itertools.product(*spec["grid"].values()):
            values = {**explicit, **dict(zip(names, point, strict=True))}
            assignment = {**spec["set"], **values}
            try:
                if model:  # a model's parameters and run keys (studies.model)
                    over = assignment
                    ms = load_model(spec["base"], over)
                    ident = json.dumps(model_identity(ms), sort_keys=True, default=str)
                    files = _files(model_files(ms), memo)
                else:
                    over = fault_overrides(base_faults, assignment, "sweep")
                    sc = load_scenario(spec["base"], over)
                    for k in values:  # which varied keys reach this case's runs
                        if k != "fault" and "[" not in k:
                            reach.setdefault(k, [sc, False])
                            reach[k][1] |= not unread_keys(sc, [k])
                    ident, files = _identity(sc), _files(scenario_files(sc), memo)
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
                tasks.append({"key": _key(ident, seed, files), "case": len(cases) - 1,
                              "seed": seed, "base": spec["base"], "overrides": o,
                              "values": values, "files": files})
    for k, (sc, read) in reach.items():  # varied, and no case's run reads it: cases alike
        if not read:  # in all but their label
            refuse_unread(sc, [k], "")
    return cases, tasks


def _label(values: dict) -> str:
    """``eps=0.001, kind=hybrid``: each key by its last part, unless two keys share it
    (``A.mu=1, B.mu=2``) or it is indexed (``fault[0].eta``)."""
    short = [k.split(".")[-1] for k in values]
    return ", ".join(f"{s if '[' not in k and short.count(s) == 1 else k}={_fmt(v)}"
                     for k, s, v in zip(values, short, values.values(), strict=True)) or "base"


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


