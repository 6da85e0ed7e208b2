"""``hycosim run-ssp PATH``: import an SSP system (``.ssp`` or ``.ssd``) or libcosim's
``OspSystemStructure.xml`` (any ``.xml``: :func:`components.fmi.read_osp`) and run it.

The system is read by :func:`components.fmi.read_ssp` (``--ssd NAME`` chooses a
system description inside an archive that holds several; ``--set
COMPONENT.VAR=VALUE`` gives start values over every binding, repeatable).

Time: the stop time is ``--stop``, else the system's default experiment. The
macro step is ``--step``; else the fixed step a tool annotation of the SSD gives
(:data:`components.fmi.ssp.STEP_NAMES`, e.g. OMSimulator's ``FixedStepMaster
stepSize``); else the smallest default step of its FMUs. A step that is not
given by ``--step`` is never longer than the run and is shortened, if needed, so
that the stop time lies on its grid.

Scheme: ``--scheme auto`` (default) runs Gauss-Seidel unless the system has an
algebraic loop (a cycle of direct-feedthrough connections), which Gauss-Seidel
cannot order; then it runs Jacobi, which breaks every loop by exchanging the
values of the previous communication point, and says so on stderr.
``--scheme gauss-seidel`` refuses a loop; ``--scheme jacobi`` always exchanges in
parallel; ``--scheme iterate`` solves every loop by iteration at each communication
point (no delay).

Initialisation: ``--initialization connected`` (default) initialises the FMUs together,
their connected inputs set from their sources at the start time (loops iterated), as FMI
defines it; ``start`` lets each leave initialisation with its inputs at their start
values.

Writes ``summary.json`` (system, ssd, start, stop, step and where it came from,
scheme and why, how initialisation converged, blocks, ``t_reached``, the end status) and
the trace (every output of every block, and the FMU variables ``--record`` names: locals,
parameters, calculated parameters, under their FMI names) in ``--format`` (``npz`` by
default; ``csv``, ``mat``, ``parquet`` as for ``hycosim run``) into ``--out`` through
:class:`studies.output.OutputDir` (locked, never mixed with an earlier run;
``--force`` replaces one, only with a complete run), and, as ``hycosim run`` does,
``figures/overview.png``: one panel per component with its numeric outputs against time
(``--no-figures`` skips it). ``summary.json``'s ``status`` says how the run ended, as for
``hycosim run``: ``ok`` (exit 0; ``end`` says whether a block ended it early), ``failed``
(a block failed part-way, an FMU's ``fmi2Error`` say: ``error`` names it, the trace up to
the last completed step is kept; exit 1), ``interrupted`` (SIGINT or SIGTERM: the trace to
the last completed step, also when an FMU hangs in ``doStep``; exit 130 / 143).
``--isolate`` runs the system in a child process (an FMU that crashes or exits fails the
run with one line), ``--timeout`` limits its wall-clock time. Bad input exits 2.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

from .model import choose_scheme, choose_step

__all__ = ["RUN_SSP_FILES", "choose_scheme", "choose_step", "overview", "parse_set",
           "register"]

#: What ``hycosim run-ssp`` writes at the top of ``--out``.
RUN_SSP_FILES = ("summary.json", "trace.npz", "trace.csv", "trace.jumps.csv",
                 "trace.signals.json", "trace.mat", "trace.parquet", "figures")

#: the overview's most panels (components) and lines per panel
_PANELS, _LINES = 8, 8

_SCHEMES = ("auto", "gauss-seidel", "jacobi", "iterate")
_INITIALIZATIONS = ("connected", "start")


def register(sub) -> None:
    p = sub.add_parser("run-ssp", help="import an SSP system of FMUs and run it",
                       description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("path", metavar="PATH", help="an .ssp archive, an .ssd file or an "
                                                "OspSystemStructure.xml")
    p.add_argument("--ssd", default=None, metavar="NAME",
                   help="the system description inside the archive (default "
                        "SystemStructure.ssd)")
    p.add_argument("--stop", type=float, default=None,
                   help="stop time, s (default: the system's default experiment)")
    p.add_argument("--step", type=float, default=None,
                   help="macro step, s (default: the SSD's fixed-step annotation, else the "
                        "smallest default step of its FMUs; never longer than the run)")
    p.add_argument("--scheme", default="auto", choices=_SCHEMES,
                   help="auto (default): Gauss-Seidel, or Jacobi when the system has an "
                        "algebraic loop")
    p.add_argument("--initialization", default="connected", choices=_INITIALIZATIONS,
                   help="connected (default): the FMUs initialised together with their "
                        "connected inputs set; start: each at its inputs' start values")
    p.add_argument("--set", action="append", default=[], metavar="COMPONENT.VAR=VALUE",
                   help="a start value over the bindings (repeatable); VALUE as in the "
                        "scenario's --set: a TOML value (finite numbers), else the text")
    p.add_argument("--record", action="append", default=[], metavar="COMPONENT.VARIABLE",
                   help="also record this FMU variable (a local, parameter or calculated "
                        "parameter, by its FMI name; repeatable)")
    p.add_argument("--format", default="npz",
                   help="comma-separated trace formats: npz, csv, mat, parquet (default npz)")
    p.add_argument("--out", default="runs/ssp", help="output folder (default runs/ssp)")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier run's results (only with a complete run)")
    p.add_argument("--no-figures", action="store_true",
                   help="write no figures/overview.png (faster)")
    from .isolate import add_isolate_options

    add_isolate_options(p)
    p.set_defaults(func=_run)


def parse_set(items: list[str]) -> dict[str, object]:
    """``["A.k=2", "B.name=x"]`` -> ``{"A.k": 2, "B.name": "x"}``: start values by the
    rules of the scenario's ``--set`` (:func:`studies.schema.parse_assignments`: a TOML
    value, else the text; NaN and inf refused), keys ``COMPONENT.VARIABLE``."""
    from .schema import parse_assignments

    return parse_assignments(items, form="COMPONENT.VARIABLE=VALUE", example="plant.k=2",
                             key_ok=lambda k: "." in k.strip(".") and not k.startswith("."))


def _simulate(d, step: float, start: float, stop: float, scheme: str, sig,
              initialization: str = "connected", record: tuple = ()) -> tuple:
    """Run the system ``d`` with the signals of ``sig`` (a
    :class:`studies.simulation.StopOnSignals`) stopping it: (trace, status, error).
    ``record``: FMU variables recorded beside every block's outputs."""
    from hycosim.automaton import Master
    from hycosim.automaton.exceptions import SimulationError

    outputs = [f"{n}.{p}" for n, b in d.blocks.items() for p in b.outputs]
    master = Master(d, step, t0=start, scheme=scheme, initialization=initialization,
                    record=[*outputs, *(r for r in record if r not in outputs)])
    sig.attach(master)
    sig.partial = lambda: _hung(master.snapshot())
    try:
        trace = master.run(stop)
    except SimulationError as exc:
        return exc.trace, "failed", {"message": str(exc), "type": type(exc).__name__,
                                     "t": exc.t, "block": exc.block}
    finally:
        sig.settle()
    return trace, "interrupted" if trace.meta.get("stopped") else "ok", None


def _hung(trace) -> tuple | None:
    """The (trace, status, error) of a run stuck in a call after a signal."""
    if trace is None:
        return None
    block = trace.meta["end"].get("block")
    return trace, "interrupted", {"message": f"block {block!r} did not return after the "
                                             f"signal; the process was ended without "
                                             f"closing it", "block": block}


def _load(path: str, ssd: str | None, values: dict):
    """The diagram of an SSP/SSD (start values over its bindings) or of libcosim's
    ``OspSystemStructure.xml`` (start values set on its simulators)."""
    from hycosim.automaton.exceptions import ParameterError, did_you_mean
    from hycosim.components.fmi import read_ssp

    if Path(path).suffix.lower() != ".xml":
        return read_ssp(path, ssd=ssd, start_values=values)
    from hycosim.components.fmi import read_osp

    if ssd is not None:
        raise ParameterError("`--ssd` chooses a description inside an .ssp archive; an "
                             "OSP system structure is one file.")
    d = read_osp(path)
    for key, value in values.items():
        name, _, var = key.partition(".")
        if name not in d.blocks:
            raise ParameterError(f"`--set`: {key!r} names no simulator"
                                 f"{did_you_mean(name, d.blocks)}.")
        d.blocks[name]._set_start(var, value)  # type: ignore[attr-defined]
    return d


def _child(path: str, ssd: str | None, values: dict, step: float, start: float, stop: float,
           scheme: str, initialization: str, record: tuple) -> tuple:
    """The child of ``run-ssp --isolate``: ((trace, status, error), the stopping signal)."""
    from .isolate import answer
    from .simulation import StopOnSignals

    with StopOnSignals() as sig:
        sig.on_hang = lambda signum: answer((sig.partial() if sig.partial else
                                             (None, "interrupted", None), signum))
        d = _load(path, ssd, values)
        result = _simulate(d, step, start, stop, scheme, sig, initialization, record)
    return result, sig.signum


def _run(args) -> int:
    from hycosim.automaton.exceptions import ParameterError
    from hycosim.automaton.validate import positive_float

    from .isolate import IsolatedRunDied, run_isolated
    from .output import OutputDir, parse_formats, write_json
    from .simulation import StopOnSignals

    if args.step is not None:
        positive_float("--step", args.step)
    from .isolate import check_isolate_options

    check_isolate_options(args)
    formats = parse_formats(args.format)
    d = _load(args.path, args.ssd, parse_set(args.set))
    start, stop = d.default_experiment or (0.0, None)
    stop = args.stop if args.stop is not None else stop
    if stop is None:
        raise ParameterError("the system has no default stop time; give --stop.")
    if stop <= start:
        raise ParameterError(f"`--stop` must be after the start time {start}; got {stop}.")
    step, step_source = choose_step(d, start, stop, args.step)
    scheme, why = choose_scheme(d, args.scheme)
    if args.scheme == "auto" and scheme == "jacobi":
        print(f"hycosim run-ssp: {why}.", file=sys.stderr)
    head = {"system": str(Path(args.path)),
            "ssd": d.ssp.ssd,  # type: ignore[attr-defined]  # (read_ssp attaches the SSP)
            "start": start, "stop": stop,
            "step": step, "step_source": step_source, "scheme": scheme, "scheme_reason": why,
            "blocks": sorted(d.blocks)}
    with StopOnSignals() as sig, OutputDir(args.out, RUN_SSP_FILES, force=args.force,
                                           last="summary.json") as out:
        def save(result: tuple, signum: int | None) -> int:
            trace, status, error = result
            summary = {**head, "status": status, "error": error,
                       "t_reached": float(trace.t[-1]) if trace is not None and len(trace.t)
                       else None, "end": None if trace is None else trace.meta.get("end"),
                       "signals": [] if trace is None else sorted(trace.signals),
                       "initialization": None if trace is None
                       else trace.meta.get("initialization"),
                       "loops": None if trace is None else trace.meta.get("loops"),
                       "figures": None}
            if status == "interrupted":
                summary["signal"] = signal.Signals(signum or signal.SIGINT).name
            if trace is not None:
                for fmt in formats if status != "interrupted" else ("npz",):
                    trace.save(out.staging / "trace", fmt)
                if status == "ok" and not args.no_figures:
                    (out.staging / "figures").mkdir()
                    overview(trace, Path(args.path).name).savefig(
                        out.staging / "figures" / "overview.png", dpi=110)
                    summary["figures"] = "figures/overview.png"
            write_json(out.staging / "summary.json", summary)
            out.commit(complete=status != "interrupted")
            return _say(args, summary, start, stop, step, step_source, scheme, out.kept_old)

        def hung(signum: int) -> None:  # from the signal-watching thread: save, then exit
            got = sig.partial() if sig.partial is not None else None
            rc = save(got or (None, "interrupted", None), signum)
            out.close()
            sys.stderr.flush()
            os._exit(rc)

        def exited() -> None:  # native code called exit() in the run (an FMU's exit(3))
            got = sig.partial() if sig.partial is not None else None
            trace = got[0] if got else None
            end = (trace.meta.get("end") if trace is not None else None) or {}
            if trace is not None:
                trace.meta["end"] = None  # the run did not end: the process was to end
            who = f"block {end['block']!r}" if end.get("block") else "native code"
            code = "exit()" if sig.exit_status is None else f"exit({sig.exit_status})"
            error = {"message": f"{who} called {code} during its call, which would have "
                                f"ended hycosim with that code", "block": end.get("block"),
                     "t": end.get("t"), "exit_status": sig.exit_status}
            rc = save((trace, "failed", error), None)
            out.close()
            sys.stderr.flush()
            os._exit(rc)

        sig.on_hang = hung
        if not args.isolate:  # an FMU's exit() in this process: a failed run, exit 1
            sig.arm_exit(exited)
        if args.isolate:
            sig.settle()  # this process only waits on the child
            try:
                result, signum = run_isolated(
                    _child, args.path, args.ssd, parse_set(args.set), step, start, stop,
                    scheme, args.initialization, tuple(args.record), timeout=args.timeout,
                    what=f"the system {Path(args.path).name!r}")
                sig.signum = sig.signum or signum
            except IsolatedRunDied as exc:
                result = (None, "failed", {"message": str(exc)})
            except KeyboardInterrupt:
                result = (None, "interrupted", {"message": "the isolated run did not send its "
                                                           "trace after the signal"})
        else:
            try:
                result = _simulate(d, step, start, stop, scheme, sig, args.initialization,
                                   tuple(args.record))
            except KeyboardInterrupt:  # before the master ran
                result = (None, "interrupted", None)
        sig.attach(None)
        rc = save(result, sig.signum)
    return rc


def _say(args, summary: dict, start, stop, step, step_source, scheme, kept_old: bool) -> int:
    """The outcome as one line (stdout for a run that ended, stderr otherwise); the exit
    code."""
    status = summary["status"]
    t = summary["t_reached"]
    at = "no sample" if t is None else f"partial trace to t = {t:.6g} s"
    if status == "failed":
        first = summary["error"]["message"].splitlines()[0]
        print(f"hycosim run-ssp: failed: {first} ({at} in {args.out})", file=sys.stderr)
        return 1
    if status == "interrupted":
        where = f"the earlier result in {args.out} is kept (--force replaces it only with a " \
                f"complete run)" if kept_old else f"{at} in {args.out}"
        why = f"; {summary['error']['message']}" if summary.get("error") else ""
        print(f"hycosim run-ssp: interrupted by {summary['signal']}{why}; {where}",
              file=sys.stderr)
        return 128 + signal.Signals[summary["signal"]].value
    print(f"hycosim run-ssp: {Path(args.path).name}: t = {start:g} .. {stop:g} s, step "
          f"{step:g} s ({step_source}), {scheme} -> {args.out}")
    return 0


def overview(trace, title: str):
    """The run at a glance: one panel per component (block) with its numeric outputs
    against time (at most :data:`_PANELS` panels of :data:`_LINES` lines; the rest named
    in the last panel's note), its modes and jumps as vertical lines. Returns a matplotlib
    figure not registered with pyplot."""
    import numpy as np
    from matplotlib.figure import Figure

    groups: dict[str, list[str]] = {}
    for name, v in trace.signals.items():
        if np.issubdtype(v.dtype, np.number) and v.dtype != bool:
            groups.setdefault(name.partition(".")[0], []).append(name)
    shown = list(groups)[:_PANELS]
    n = max(1, len(shown))
    fig = Figure(figsize=(8.0, 1.2 + 1.7 * n))
    axs = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    t = trace.t
    for ax, block in zip(axs, shown, strict=False):
        lines = [(f"{name}{'' if w == 1 else f'[{j}]'}", col)
                 for name in groups[block]
                 for w in [trace.signals[name].reshape(len(t), -1).shape[1]]
                 for j, col in enumerate(trace.signals[name].reshape(len(t), -1).T)]
        for label, col in lines[:_LINES]:
            ax.plot(t, col, lw=1.0, label=label.partition(".")[2] or label)
        ax.set_ylabel(block, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6.5, loc="upper right",
                  ncol=min(4, max(1, len(lines[:_LINES]))),
                  title=None if len(lines) <= _LINES else f"{_LINES} of {len(lines)}",
                  title_fontsize=6.5)
        for jump in trace.jumps:
            ax.axvline(jump.t, color="0.6", lw=0.6, ls=":")
    if not shown:
        axs[0].text(0.5, 0.5, "no numeric outputs", ha="center", va="center",
                    transform=axs[0].transAxes)
    rest = list(groups)[_PANELS:]
    if rest:
        axs[-1].annotate(f"not shown: {', '.join(rest)}", (0, -0.45),
                         xycoords="axes fraction", fontsize=7)
    axs[-1].set_xlabel("time [s]")
    fig.suptitle(f"{title}: {len(trace.signals)} signals, t = {t[0]:g} .. {t[-1]:g} s",
                 fontsize=10)
    fig.tight_layout()
    return fig
