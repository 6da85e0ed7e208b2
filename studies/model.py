"""Your own model under ``hycosim run`` and ``hycosim sweep``: a Python file, an FMU or an SSP.

A *model* is one of

- a **Python file** (``.py``) that defines ``build(params)`` returning a
  :class:`~automaton.Diagram`, and optionally ``PARAMETERS`` (a dict of the
  parameters' defaults: the names ``--set`` and sweeps may address),
  ``metrics(trace)`` or ``metrics(trace, params)`` (a dict of numbers or lists of
  numbers: the run's metrics), ``DT`` and ``DURATION`` (the run's defaults, s),
  ``RECORD`` (what to record, as :class:`~automaton.Master`'s ``record``; default
  every output) and ``BATCH = True`` (below). ``build`` gets ``params``, the
  defaults with the given values over them, and the run's seed as ``seed=`` if its
  signature has a ``seed`` parameter;
- a co-simulation **FMU** (``.fmu``): one block, its parameters are FMU variables
  set as start values by name (``--set mu=2``);
- an **SSP** (``.ssp`` archive or ``.ssd`` file, :func:`components.fmi.read_ssp`):
  its parameters are ``Component.variable`` start values over every binding
  (``--set B.mu=2.5``);
- a **model file** (``.toml``) with the key ``model`` (one of the above, relative to
  the file) and optionally ``duration``, ``dt``, ``start``, ``seed``, ``scheme``
  (``auto``, ``gauss-seidel``, ``jacobi``), ``ssd``, ``[parameters]`` and
  ``[output]`` (``record_every``, ``dtype``), as ``hycosim run`` writes it in
  ``scenario.toml``.

Overrides (``--set KEY=VALUE``, a sweep's ``[set]``, ``[vary]`` and ``cases``) name
the run keys above (``duration``, ``dt``, ``output.record_every``...) or a
parameter, bare (``k``, ``B.mu``) or as ``parameters.NAME`` (for a parameter
whose name is also a run key). A name the model does not have is refused with the
names it has.

Time: ``dt`` is the given one, else the Python file's ``DT``, else the SSD's
fixed-step annotation or the smallest default step of the FMUs; ``duration`` the
given one, else ``DURATION``, else the default experiment's stop time less its
start.

Without ``metrics`` every recorded signal gives ``NAME.final``, ``NAME.rms`` and
``NAME.max_abs`` (per component for a vector). A model that sets ``BATCH = True``
is built as ``build(params, seeds=[...])`` for several seeds at once; every signal
it records must then have the copy as its second axis, ``(K, len(seeds), ...)``,
and each copy's trace is that slice (the sweep's ``--batch``).
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from hycosim.automaton import Diagram, Master, Trace
from hycosim.automaton.exceptions import ParameterError, SimulationError, did_you_mean

__all__ = ["MODEL_SUFFIXES", "RUN_KEYS", "ModelScenario", "choose_scheme", "choose_step",
           "default_metrics", "dump_model", "is_model", "isolated_model_child", "load_model",
           "model_figures", "model_files", "model_identity", "simulate_model",
           "simulate_model_interruptible"]

#: File suffixes of the models and their kinds.
MODEL_SUFFIXES = {".py": "python", ".fmu": "fmu", ".ssp": "ssp", ".ssd": "ssp"}
#: The keys of a model file (and of overrides) that set the run, not a parameter.
RUN_KEYS = ("model", "name", "duration", "dt", "start", "seed", "scheme", "ssd",
            "output.record_every", "output.dtype")
_SCHEMES = ("auto", "gauss-seidel", "jacobi")
_DOC = "see docs/own_model.md"


@dataclass(frozen=True)
class ModelScenario:
    """A model and how to run it, loaded and checked by :func:`load_model`."""

    name: str
    model: str                     #: the model's file, absolute
    kind: str                      #: python, fmu or ssp
    duration: float
    dt: float
    dt_source: str                 #: where ``dt`` came from
    start: float = 0.0
    seed: int = 1
    scheme: str = "auto"
    ssd: str | None = None
    record_every: int = 1
    dtype: str = "float64"
    #: the parameters given (a Python model's: its defaults with these over them)
    parameters: dict[str, Any] = field(default_factory=dict)
    source: str | None = None      #: the model file (.toml) it came from, if any

    @property
    def batch(self) -> bool:
        """Whether the model builds many seeds at once (``BATCH = True``)."""
        return self.kind == "python" and bool(getattr(_module(self.model), "BATCH", False))


def is_model(ref: str | Path) -> bool:
    """Whether ``ref`` names a model (a ``.py``, ``.fmu``, ``.ssp`` or ``.ssd`` file, or a
    ``.toml`` with the key ``model``) rather than a formation scenario."""
    p = Path(str(ref))
    if p.suffix.lower() in MODEL_SUFFIXES:
        return True
    if p.suffix.lower() == ".toml" and p.is_file():
        from .scenario import read_toml

        try:  # a file that cannot spell the key has none: not parsed twice (a scenario of
            # 4096 agents' offsets takes 0.2 s to parse)
            text = p.read_bytes()
        except OSError:
            text = b"model"
        if b"model" not in text and b"\\u" not in text and b"\\U" not in text:
            return False
        return "model" in read_toml(p, "`scenario` file")
    return False


# ------------------------------------------------------------------------- Python files

_MODULES: dict[tuple[str, int, int], ModuleType] = {}


def _module(path: str) -> ModuleType:
    """The Python model file ``path`` imported (once per version of the file)."""
    st = Path(path).stat()
    key = (path, st.st_mtime_ns, st.st_size)
    if key in _MODULES:
        return _MODULES[key]
    name = "hycosim_model_" + hashlib.sha256(path.encode()).hexdigest()[:12]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ParameterError(f"`model` {path!r} cannot be imported as a Python file.")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses and pickling look their module up here
    try:
        spec.loader.exec_module(mod)
    except Exception as exc:  # the user's file: one line naming it, the cause chained
        sys.modules.pop(name, None)
        raise ParameterError(f"`model` {path!r} failed to import: {type(exc).__name__}: "
                             f"{exc}") from exc
    if not callable(getattr(mod, "build", None)):
        raise ParameterError(f"`model` {path!r} must define build(params) returning a "
                             f"Diagram ({_DOC}); it defines none.")
    defaults = getattr(mod, "PARAMETERS", {})
    if not isinstance(defaults, dict) or not all(isinstance(k, str) for k in defaults):
        raise ParameterError(f"`PARAMETERS` in {path!r} must be a dict of parameter names "
                             f"to default values; got {defaults!r}.")
    _MODULES[key] = mod
    return mod


def _typed(name: str, default: Any, value: Any) -> Any:
    """``value`` for a parameter whose default is ``default``: an int where a float is
    expected becomes a float; another type than the default's is refused."""
    if default is None or type(value) is type(default):
        return value
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    raise ParameterError(f"parameter `{name}` must be a {type(default).__name__} (its default "
                         f"is {default!r}); got {value!r}.")


def _python_parameters(path: str, given: dict[str, Any]) -> dict[str, Any]:
    defaults = dict(getattr(_module(path), "PARAMETERS", {}))
    for k in given:
        if k not in defaults:
            raise ParameterError(f"`{k}` is no parameter of the model {Path(path).name!r}"
                                 f"{did_you_mean(k, defaults)}; its parameters "
                                 f"(PARAMETERS): {', '.join(defaults) or 'none'}.")
    return {**defaults, **{k: _typed(k, defaults[k], v) for k, v in given.items()}}


# ------------------------------------------------------------------------------ loading

def _diagram(ms: ModelScenario, seed: int | None = None, seeds: list[int] | None = None
             ) -> Diagram:
    """The model's diagram, for ``seed`` (or for ``seeds`` at once, a batch model)."""
    if ms.kind == "fmu":
        from hycosim.components.fmi import FMUBlock

        d = Diagram([FMUBlock(_block_name(ms.model), ms.model, parameters=ms.parameters)])
        return d
    if ms.kind == "ssp":
        from hycosim.components.fmi import read_ssp

        return read_ssp(ms.model, ssd=ms.ssd, start_values=ms.parameters)
    mod = _module(ms.model)
    params = dict(ms.parameters)
    sig = inspect.signature(mod.build).parameters
    if seeds is not None:
        d = mod.build(params, seeds=list(seeds))
    elif "seed" in sig:
        d = mod.build(params, seed=ms.seed if seed is None else seed)
    else:
        d = mod.build(params)
    if not isinstance(d, Diagram):
        raise ParameterError(f"build() of the model {Path(ms.model).name!r} must return a "
                             f"Diagram; got {type(d).__name__}.")
    return d


def _block_name(path: str) -> str:
    """An FMU model's block name: its file stem with what a block name cannot hold as ``_``."""
    import re

    return re.sub(r"[^A-Za-z0-9_]", "_", Path(path).stem) or "fmu"


def choose_scheme(diagram: Diagram, scheme: str) -> tuple[str, str]:
    """``(scheme, why)``: ``auto`` is Gauss-Seidel unless the diagram has an algebraic loop
    (then Jacobi, which breaks it with the previous communication point's values);
    ``gauss-seidel`` refuses a loop, ``jacobi`` is always Jacobi, ``iterate`` solves every
    loop by iteration at each communication point."""
    from hycosim.automaton.exceptions import AlgebraicLoopError

    if scheme in ("jacobi", "iterate"):
        return scheme, f"--scheme {scheme}"
    try:
        diagram.build()
    except AlgebraicLoopError as exc:
        if scheme == "gauss-seidel":
            raise AlgebraicLoopError(str(exc).replace("scheme='jacobi'", "--scheme jacobi"),
                                     exc.cycle) from None
        loop = " -> ".join([*exc.cycle, exc.cycle[0]])
        return "jacobi", (f"algebraic loop {loop}: Gauss-Seidel cannot order it, so Jacobi "
                          f"breaks it with the previous communication point's values "
                          f"(--scheme gauss-seidel refuses it)")
    return "gauss-seidel", ("--scheme gauss-seidel" if scheme == "gauss-seidel"
                            else "no algebraic loop")


def choose_step(diagram: Diagram, start: float, stop: float, given: float | None,
                option: str = "--step") -> tuple[float, str]:
    """``(step, where it came from)``: ``given``; else the SSD's fixed-step annotation;
    else the smallest default step of the diagram's FMUs; a step not given is never
    longer than the run and is shortened, if needed, to put ``stop`` on its grid.
    ``option``: how the user gives a step, for the message when none is found."""
    if given is not None:
        return given, "--step"
    info = getattr(diagram, "ssp", None)
    if info is not None and info.step is not None:
        step, where = info.step, f"the SSD ({info.step_source})"
    else:
        exps = [getattr(getattr(b, "md", None), "defaultExperiment", None)
                for b in diagram.blocks.values()]
        steps = [float(e.stepSize) for e in exps if e is not None and e.stepSize]
        if not steps:
            raise ParameterError(f"neither the SSD nor any FMU of the system gives a step "
                                 f"size; give {option}.")
        step, where = min(steps), "the smallest default step of the FMUs"
    span = stop - start
    n = max(1, math.ceil(span / step * (1 - 1e-12)))
    if abs(span / n - step) > 1e-12 * step:
        where += f", shortened from {step:g} s to put the stop time on its grid"
    return span / n, where


def _fmu_default_experiment(d: Diagram) -> tuple[float, float | None] | None:
    exp = [e for b in d.blocks.values()
           if (e := getattr(getattr(b, "md", None), "defaultExperiment", None)) is not None]
    if not exp:
        return None
    start = float(exp[0].startTime or 0.0)
    stop = exp[0].stopTime
    return start, None if stop is None else float(stop)


def _number(key: str, value: Any, low: float = 0.0) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not low < value < float("inf"):
        raise ParameterError(f"`{key}` must be a number > {low:g}; got {value!r}.")
    return float(value)


def load_model(ref: str | Path, overrides: dict[str, Any] | None = None) -> ModelScenario:
    """Load and check a model (see the module's text) with ``overrides`` applied.

    The model is imported (a Python file) or read (an FMU's description, an SSP's
    system) here, so a parameter it does not have, a value of the wrong type or a
    missing step or duration raises :class:`ParameterError` before anything runs.
    """
    from .scenario import read_toml

    path = Path(str(ref))
    data: dict[str, Any] = {}
    source = None
    if path.suffix.lower() == ".toml":
        if not path.is_file():
            raise ParameterError(f"`model` file {str(path)!r} does not exist.")
        data = read_toml(path, "`model` file")
        source = str(path.resolve())
        m = data.get("model")
        if not isinstance(m, str) or Path(m).suffix.lower() not in MODEL_SUFFIXES:
            raise ParameterError(f"key `model` of {str(path)!r} must name a "
                                 f"{', '.join(MODEL_SUFFIXES)} file; got {m!r}.")
        path = (path.parent / m) if not Path(m).is_absolute() else Path(m)
        data = _flatten(data)
    if path.suffix.lower() not in MODEL_SUFFIXES:
        raise ParameterError(f"`model` must be a {', '.join(MODEL_SUFFIXES)} or .toml file; "
                             f"got {str(ref)!r}.")
    if not path.is_file():
        raise ParameterError(f"`model` {str(path)!r} does not exist.")
    kind = MODEL_SUFFIXES[path.suffix.lower()]
    model = str(path.resolve())
    run: dict[str, Any] = {}
    params: dict[str, Any] = {}
    for k, v in [*data.items(), *(overrides or {}).items()]:
        if k.startswith("parameters."):
            params[k[len("parameters."):]] = v
        elif k in RUN_KEYS:
            run[k] = v
        elif k.startswith("output."):
            raise ParameterError(f"unknown key `{k}`{did_you_mean(k, RUN_KEYS)}; the run "
                                 f"keys: {', '.join(RUN_KEYS)}.")
        else:
            params[k] = v
    run.pop("model", None)
    for k in ("name", "ssd"):
        if k in run and not isinstance(run[k], str):
            raise ParameterError(f"`{k}` must be a string; got {run[k]!r}.")
    if "ssd" in run and kind != "ssp":
        raise ParameterError(f"`ssd` chooses a system description of an SSP; the model "
                             f"{path.name!r} is a {kind} model.")
    scheme = run.get("scheme", "auto")
    if scheme not in _SCHEMES:
        raise ParameterError(f"`scheme` must be one of {', '.join(_SCHEMES)}; got {scheme!r}"
                             f"{did_you_mean(str(scheme), _SCHEMES)}.")
    seed = run.get("seed", 1)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ParameterError(f"`seed` must be an int in [0, 2**63 - 1]; got {seed!r}.")
    every = run.get("output.record_every", 1)
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ParameterError(f"`output.record_every` must be an int >= 1; got {every!r}.")
    dtype = run.get("output.dtype", "float64")
    if dtype not in ("float64", "float32"):
        raise ParameterError(f"`output.dtype` must be 'float64' or 'float32'; got {dtype!r}.")
    start = float(_number("start", run["start"], -float("inf"))) if "start" in run else None
    given_dt = _number("dt", run["dt"]) if "dt" in run else None
    duration = _number("duration", run["duration"]) if "duration" in run else None
    if kind == "python":
        mod = _module(model)
        params = _python_parameters(model, params)
        start = 0.0 if start is None else start
        if given_dt is None and getattr(mod, "DT", None) is not None:
            given_dt, dt_source = _number("DT", mod.DT), "the model's DT"
        else:
            dt_source = "dt"
        if duration is None and getattr(mod, "DURATION", None) is not None:
            duration = _number("DURATION", mod.DURATION)
        if given_dt is None:
            raise ParameterError(f"the model {path.name!r} sets no DT; give the step as "
                                 f"`dt` (--set dt=0.01).")
        if duration is None:
            raise ParameterError(f"the model {path.name!r} sets no DURATION; give "
                                 f"`duration` (--duration SECONDS).")
        dt = given_dt
    else:
        ms0 = ModelScenario("", model, kind, 1.0, 1.0, "", ssd=run.get("ssd"),
                            parameters=params)
        d = _diagram(ms0)  # reads the FMUs, checks every parameter name and value
        exp = d.default_experiment if kind == "ssp" else _fmu_default_experiment(d)
        start = (exp[0] if exp else 0.0) if start is None else start
        if duration is None:
            if not exp or exp[1] is None:
                raise ParameterError(f"the model {path.name!r} has no default stop time; "
                                     f"give `duration` (--duration SECONDS).")
            duration = _number("duration (the default experiment's)", exp[1] - start)
        dt, dt_source = choose_step(d, start, start + duration, given_dt,
                                    "the step as `dt` (--set dt=0.01)")
        if given_dt is not None:
            dt_source = "dt"
    name = run.get("name") or path.stem
    return ModelScenario(name=name, model=model, kind=kind, duration=float(duration),
                         dt=float(dt), dt_source=dt_source, start=float(start), seed=seed,
                         scheme=scheme, ssd=run.get("ssd"), record_every=every, dtype=dtype,
                         parameters=params, source=source)


def _flatten(data: dict, prefix: str = "") -> dict:
    """A model file's tables as dotted keys (``[parameters] k = 1`` -> ``parameters.k``);
    parameter names keep their own dots (``B.mu``)."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and not key.startswith("parameters."):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def dump_model(ms: ModelScenario) -> str:
    """``ms`` as a model file (TOML) that :func:`load_model` reads back to ``ms``."""
    import tomli_w

    doc: dict[str, Any] = {"model": ms.model, "name": ms.name, "duration": ms.duration,
                           "dt": ms.dt, "start": ms.start, "seed": ms.seed,
                           "scheme": ms.scheme}
    if ms.ssd is not None:
        doc["ssd"] = ms.ssd
    doc["output"] = {"record_every": ms.record_every, "dtype": ms.dtype}
    doc["parameters"] = ms.parameters
    return tomli_w.dumps(doc)


def model_identity(ms: ModelScenario) -> dict[str, Any]:
    """What makes a run of ``ms`` what it is: not its name, source file or seed (a sweep
    keys each run by this, the seed and :func:`model_files`' contents)."""
    d = asdict(ms)
    for k in ("name", "source", "seed", "dt_source"):
        d.pop(k)
    return d


def model_files(ms: ModelScenario) -> list[str]:
    """The files a run of ``ms`` reads: the model's file (a Python file's own imports are
    not followed)."""
    return [ms.model]


# ------------------------------------------------------------------------------ running

def _finite(a: Any) -> Any:
    """Plain floats, non-finite ones as None (strict JSON)."""
    from .metrics import json_floats

    return json_floats(a)


def default_metrics(trace: Trace) -> dict[str, Any]:
    """``NAME.final``, ``NAME.rms`` and ``NAME.max_abs`` of every numeric recorded signal
    (a list per component for a vector signal); ``{}`` for a trace of no sample."""
    out: dict[str, Any] = {}
    if len(trace.t) == 0:
        return out
    for name in sorted(trace.signals):
        v = np.asarray(trace.signals[name])
        if v.dtype.kind not in "fiub":
            continue
        v = v.reshape(len(trace.t), -1).astype(float)
        with np.errstate(all="ignore"):
            stats = {"final": v[-1], "rms": np.sqrt(np.mean(v * v, axis=0)),
                     "max_abs": np.max(np.abs(v), axis=0)}
        for k, x in stats.items():
            vals = _finite(x)
            out[f"{name}.{k}"] = vals[0] if len(vals) == 1 else vals
    return out


def _metrics(ms: ModelScenario, trace: Trace) -> dict[str, Any]:
    if ms.kind != "python" or not callable(getattr(_module(ms.model), "metrics", None)):
        return default_metrics(trace)
    fn = _module(ms.model).metrics
    n = len(inspect.signature(fn).parameters)
    got = fn(trace, dict(ms.parameters)) if n >= 2 else fn(trace)
    if not isinstance(got, dict) or not all(isinstance(k, str) for k in got):
        raise ParameterError(f"metrics() of the model {Path(ms.model).name!r} must return a "
                             f"dict of metric names to numbers; got {type(got).__name__}.")
    return {k: _finite(v) if isinstance(v, (list, tuple, np.ndarray)) else
            _finite([v])[0] if isinstance(v, (int, float, np.number)) and
            not isinstance(v, bool) else v for k, v in got.items()}


def _split(trace: Trace, seeds: list[int]) -> list[Trace]:
    """A batch model's trace as one trace per copy (the second axis of every signal)."""
    n = len(seeds)
    for name, v in trace.signals.items():
        if v.ndim < 2 or v.shape[1] != n:
            raise ParameterError(f"a model with BATCH = True must record every signal with "
                                 f"the copy as its second axis, (K, {n}, ...); signal "
                                 f"{name!r} has shape {v.shape}.")
    return [Trace(trace.t, {k: v[:, r] for k, v in trace.signals.items()},
                  meta=dict(trace.meta)) for r in range(n)]


def simulate_model(ms: ModelScenario, *, seeds: list[int] | None = None,
                   progress: bool | None = None,
                   on_master: Callable[[Master], None] | None = None,
                   on_partial: Callable[[Callable], None] | None = None
                   ) -> list[tuple[Trace, dict]]:
    """Build and run ``ms``; one ``(trace, summary)`` per seed of ``seeds`` (default: the
    scenario's seed alone; several need a batch model, or run one by one).

    A run that fails part-way does not raise: its partial trace and a summary with
    ``status = "failed"`` and the ``error`` come back; a model that cannot be built
    raises. ``summary["status"]`` is ``ok``, ``failed``, ``terminated`` (a block ended
    the run) or ``interrupted`` (``Master.request_stop``, e.g. a signal).
    ``on_partial`` is called with a function that gives, from another thread while the
    run is stuck in a block's call (a model's ``do_step`` that never returns), the
    (trace, summary) of the first seed recorded so far (``interrupted``; None before the
    run starts), as :func:`studies.simulation.simulate_scenario` does.
    """
    many = seeds is not None and len(seeds) > 1
    if many and not ms.batch:
        raise ParameterError(f"several seeds at once need a model with BATCH = True; "
                             f"{Path(ms.model).name!r} has none.")
    seeds = list(seeds) if seeds is not None else [ms.seed]
    d = _diagram(ms, seed=seeds[0], seeds=seeds if ms.batch else None)
    scheme, why = choose_scheme(d, ms.scheme)
    record = getattr(_module(ms.model), "RECORD", None) if ms.kind == "python" else None
    master = Master(d, ms.dt, t0=ms.start, scheme=scheme, record=record, progress=progress,
                    record_every=ms.record_every, record_dtype=ms.dtype)
    if on_master is not None:
        on_master(master)
    wall = time.perf_counter()
    if on_partial is not None:
        def partial():
            tr = master.snapshot()  # (stopped: the summary says interrupted)
            return None if tr is None else \
                _summaries(ms, tr, seeds, None, time.perf_counter() - wall, scheme, why)[0]
        on_partial(partial)
    error = None
    try:
        trace = master.run(ms.start + ms.duration)
    except SimulationError as exc:
        trace, error = exc.trace, exc
    wall = time.perf_counter() - wall
    return _summaries(ms, trace, seeds, error, wall, scheme, why)


def _summaries(ms: ModelScenario, trace: Trace, seeds: list[int], error, wall: float,
               scheme: str, why: str) -> list[tuple[Trace, dict]]:
    """The (trace, summary) of each seed of a model's run from the master's ``trace``."""
    traces = _split(trace, seeds) if ms.batch else [trace]
    out = []
    for seed, tr in zip(seeds, traces, strict=True):
        summary: dict[str, Any] = {
            "model": ms.name, "kind": ms.kind, "file": ms.model, "status": "ok",
            "t_reached": float(tr.t[-1]) if len(tr.t) else None, "error": None,
            "end": trace.meta.get("end"), "seed": seed, "start": ms.start, "dt": ms.dt,
            "dt_source": ms.dt_source, "duration_s": ms.duration, "scheme": scheme,
            "scheme_reason": why,
            "steps": int(round((tr.t[-1] - tr.t[0]) / ms.dt)) if len(tr.t) else 0,
            "wall_time_s": wall / len(seeds), "parameters": dict(ms.parameters),
            "recording": {"every": ms.record_every, "dtype": ms.dtype, "samples": len(tr.t)},
            "signals": sorted(tr.signals), "warnings": [], "metrics": None}
        if error is not None:
            summary["status"] = "failed"
            summary["error"] = {"message": str(error), "type": type(error).__name__,
                                "t": error.t, "block": error.block, "port": error.port}
        elif trace.meta.get("stopped"):
            summary["status"] = "interrupted"
        elif summary["end"] and summary["end"]["reason"] not in ("completed", "stop requested"):
            summary["status"] = "terminated"
        if summary["status"] != "interrupted":
            try:
                summary["metrics"] = _metrics(ms, tr)
            except Exception as exc:  # noqa: BLE001 - the user's metrics: the run is kept
                summary["status"] = "failed"
                summary["error"] = {"message": f"metrics(): {type(exc).__name__}: {exc}",
                                    "type": type(exc).__name__}
        out.append((tr, summary))
    return out


def simulate_model_interruptible(ms: ModelScenario, progress: bool, stop: Any
                                 ) -> tuple[Trace | None, dict, None]:
    """:func:`simulate_model` with ``stop`` (a :class:`studies.simulation.StopOnSignals`)
    stopping the master, and giving it the partial trace of a run stuck in a call (a
    model's hung ``do_step``: :func:`studies.simulation.hung_run`); a signal while the
    model is built gives no trace and an ``interrupted`` summary. Returns (trace,
    summary, None) as ``hycosim run`` wants."""
    from .simulation import no_trace_summary

    def put(fn: Callable) -> None:
        stop.partial = fn

    try:
        with np.errstate(over="ignore", invalid="ignore"):
            trace, summary = simulate_model(ms, progress=progress, on_master=stop.attach,
                                            on_partial=put)[0]
    except KeyboardInterrupt:  # while the model was being built: nothing ran
        return None, no_trace_summary(ms, "interrupted"), None
    return trace, summary, None


def isolated_model_child(ms: ModelScenario, progress: bool):
    """The child of ``hycosim run MODEL --isolate``: the run, its summary and the signal
    that stopped it."""
    from .simulation import StopOnSignals

    with StopOnSignals() as stop:
        trace, summary, _ = simulate_model_interruptible(ms, progress, stop)
    return trace, summary, stop.signum


def model_figures(folder: Path, trace: Trace, summary: dict, which: bool | str = True
                  ) -> list[Path]:
    """``folder/overview.png``: every recorded numeric signal against time (up to 12
    panels, the first 12 by name)."""
    from .figures import plt

    names = [n for n in sorted(trace.signals) if np.asarray(trace.signals[n]).dtype.kind in "fiub"]
    if not names or len(trace.t) == 0:
        return []
    shown = names[:12]
    p = plt()
    ncol = min(3, len(shown))
    nrow = math.ceil(len(shown) / ncol)
    fig, axes = p.subplots(nrow, ncol, figsize=(4.4 * ncol, 2.6 * nrow), squeeze=False,
                           sharex=True)
    for ax, n in zip(axes.flat, shown, strict=False):
        ax.plot(trace.t, np.asarray(trace.signals[n]).reshape(len(trace.t), -1), lw=1)
        ax.set_title(n, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(shown):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    more = f" (12 of {len(names)} signals)" if len(names) > 12 else ""
    fig.suptitle(f"{summary.get('model', '')}: {summary.get('status', '')}{more}", fontsize=10)
    fig.tight_layout()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "overview.png"
    fig.savefig(path, dpi=110)
    p.close(fig)
    return [path]
