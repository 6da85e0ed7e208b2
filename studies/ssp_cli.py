"""``hycosim run-ssp PATH``: import an SSP system (``.ssp`` or ``.ssd``) and run it.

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
parallel.

Writes ``summary.json`` (system, ssd, start, stop, step and where it came from,
scheme and why, blocks, ``t_reached``, the end status) and the trace (every
output of every block) in ``--format`` (``npz`` by default; ``csv``, ``mat``,
``parquet`` as for ``hycosim run``) into ``--out`` through
:class:`studies.output.OutputDir` (locked, never mixed with an earlier run;
``--force`` replaces one, only with a complete run). ``summary.json``'s ``status``
says how the run ended, as for ``hycosim run``: ``ok`` (exit 0; ``end`` says whether
a block ended it early), ``failed`` (a block failed part-way, an FMU's
``fmi2Error`` say: ``error`` names it, the trace up to the last completed step is
kept; exit 1), ``interrupted`` (SIGINT or SIGTERM: the trace to the last completed
step, also when an FMU hangs in ``doStep``; exit 130 / 143). ``--isolate`` runs the
system in a child process (an FMU that crashes or exits fails the run with one line),
``--timeout`` limits its wall-clock time. Bad input exits 2.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

from .model import choose_scheme, choose_step

__all__ = ["RUN_SSP_FILES", "choose_scheme", "choose_step", "parse_set", "register"]

#: What ``hycosim run-ssp`` writes at the top of ``--out``.
RUN_SSP_FILES = ("summary.json", "trace.npz", "trace.csv", "trace.jumps.csv",
                 "trace.signals.json", "trace.mat", "trace.parquet")

_SCHEMES = ("auto", "gauss-seidel", "jacobi")


def register(sub) -> None:
    p = sub.add_parser("run-ssp", help="import an SSP system of FMUs and run it",
                       description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("path", metavar="PATH", help="an .ssp archive or an .ssd file")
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
    p.add_argument("--set", action="append", default=[], metavar="COMPONENT.VAR=VALUE",
                   help="a start value over the bindings (repeatable)")
    p.add_argument("--format", default="npz",
                   help="comma-separated trace formats: npz, csv, mat, parquet (default npz)")
    p.add_argument("--out", default="runs/ssp", help="output folder (default runs/ssp)")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier run's results (only with a complete run)")
    from .isolate import add_isolate_options

    add_isolate_options(p)
    p.set_defaults(func=_run)


def parse_set(items: list[str]) -> dict[str, object]:
    """``["A.k=2", "B.name=x"]`` -> ``{"A.k": 2, "B.name": "x"}``: an int, a float,
    ``true``/``false``, else the text."""
    from hycosim.automaton.exceptions import ParameterError

    out: dict[str, object] = {}
    for item in items:
        key, eq, raw = item.partition("=")
        if not eq or "." not in key.strip(".") or key.startswith("."):
            raise ParameterError(f"`--set` must be COMPONENT.VARIABLE=VALUE; got {item!r}.")
        value: object = raw
        for conv in (int, float):
            try:
                value = conv(raw)
                break
            except ValueError:
                pass
        if raw.lower() in ("true", "false"):
            value = raw.lower() == "true"
        out[key] = value
    return out


def _simulate(d, step: float, start: float, stop: float, scheme: str, sig) -> tuple:
    """Run the system ``d`` with the signals of ``sig`` (a
    :class:`studies.simulation.StopOnSignals`) stopping it: (trace, status, error)."""
    from hycosim.automaton import Master
    from hycosim.automaton.exceptions import SimulationError

    master = Master(d, step, t0=start, scheme=scheme)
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


def _child(path: str, ssd: str | None, values: dict, step: float, start: float, stop: float,
           scheme: str) -> tuple:
    """The child of ``run-ssp --isolate``: ((trace, status, error), the stopping signal)."""
    from hycosim.components.fmi import read_ssp

    from .isolate import answer
    from .simulation import StopOnSignals

    with StopOnSignals() as sig:
        sig.on_hang = lambda signum: answer((sig.partial() if sig.partial else
                                             (None, "interrupted", None), signum))
        d = read_ssp(path, ssd=ssd, start_values=values)
        result = _simulate(d, step, start, stop, scheme, sig)
    return result, sig.signum


def _run(args) -> int:
    from hycosim.automaton.exceptions import ParameterError
    from hycosim.automaton.validate import positive_float
    from hycosim.components.fmi import read_ssp

    from .isolate import IsolatedRunDied, run_isolated
    from .output import OutputDir, parse_formats, write_json
    from .simulation import StopOnSignals

    if args.step is not None:
        positive_float("--step", args.step)
    from .isolate import check_isolate_options

    check_isolate_options(args)
    formats = parse_formats(args.format)
    d = read_ssp(args.path, ssd=args.ssd, start_values=parse_set(args.set))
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
    head = {"system": str(Path(args.path)), "ssd": d.ssp.ssd, "start": start, "stop": stop,
            "step": step, "step_source": step_source, "scheme": scheme, "scheme_reason": why,
            "blocks": sorted(d.blocks)}
    with StopOnSignals() as sig, OutputDir(args.out, RUN_SSP_FILES, force=args.force,
                                           last="summary.json") as out:
        def save(result: tuple, signum: int | None) -> int:
            trace, status, error = result
            summary = {**head, "status": status, "error": error,
                       "t_reached": float(trace.t[-1]) if trace is not None and len(trace.t)
                       else None, "end": None if trace is None else trace.meta.get("end"),
                       "signals": [] if trace is None else sorted(trace.signals)}
            if status == "interrupted":
                summary["signal"] = signal.Signals(signum or signal.SIGINT).name
            if trace is not None:
                for fmt in formats if status != "interrupted" else ("npz",):
                    trace.save(out.staging / "trace", fmt)
            write_json(out.staging / "summary.json", summary)
            out.commit(complete=status != "interrupted")
            return _say(args, summary, start, stop, step, step_source, scheme, out.kept_old)

        def hung(signum: int) -> None:  # from the signal-watching thread: save, then exit
            got = sig.partial() if sig.partial is not None else None
            rc = save(got or (None, "interrupted", None), signum)
            out.close()
            sys.stderr.flush()
            os._exit(rc)

        sig.on_hang = hung
        if args.isolate:
            sig.settle()  # this process only waits on the child
            try:
                result, signum = run_isolated(
                    _child, args.path, args.ssd, parse_set(args.set), step, start, stop,
                    scheme, timeout=args.timeout, what=f"the system {Path(args.path).name!r}")
                sig.signum = sig.signum or signum
            except IsolatedRunDied as exc:
                result = (None, "failed", {"message": str(exc)})
            except KeyboardInterrupt:
                result = (None, "interrupted", {"message": "the isolated run did not send its "
                                                           "trace after the signal"})
        else:
            try:
                result = _simulate(d, step, start, stop, scheme, sig)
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
