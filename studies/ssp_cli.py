"""``hycosim run-ssp PATH``: import an SSP system (``.ssp`` or ``.ssd``) and run it.

The stop time is ``--stop``, else the system's default experiment; the macro
step is ``--step``, else the smallest default step size of its FMUs. Writes
``summary.json`` (system, start, stop, step, blocks, ``t_reached``) and
``trace.npz`` / ``trace.csv`` (every output of every block) into ``--out``
through :class:`studies.output.OutputDir` (locked, never mixed with an earlier
run; ``--force`` replaces one). A run that fails writes nothing (exit 1); bad
input exits 2.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["RUN_SSP_FILES", "register"]

#: What ``hycosim run-ssp`` writes at the top of ``--out``.
RUN_SSP_FILES = ("summary.json", "trace.npz", "trace.csv", "trace.jumps.csv",
                 "trace.signals.json")


def register(sub) -> None:
    p = sub.add_parser("run-ssp", help="import an SSP system of FMUs and run it",
                       description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("path", metavar="PATH", help="an .ssp archive or an .ssd file")
    p.add_argument("--stop", type=float, default=None,
                   help="stop time, s (default: the system's default experiment)")
    p.add_argument("--step", type=float, default=None,
                   help="macro step, s (default: the smallest default step of its FMUs)")
    p.add_argument("--out", default="runs/ssp", help="output folder (default runs/ssp)")
    p.add_argument("--force", action="store_true", help="replace an earlier run's results")
    p.set_defaults(func=_run)


def _default_step(diagram) -> float | None:
    steps = [float(b.md.defaultExperiment.stepSize) for b in diagram.blocks.values()
             if getattr(getattr(b, "md", None), "defaultExperiment", None) is not None
             and b.md.defaultExperiment.stepSize]
    return min(steps) if steps else None


def _run(args) -> int:
    from automaton import Master
    from components.fmi.ssp import read_ssp
    from automaton.exceptions import ParameterError
    from automaton.validate import positive_float

    from .output import OutputDir, write_json

    if args.step is not None:
        positive_float("--step", args.step)
    d = read_ssp(args.path)
    start, stop = d.default_experiment or (0.0, None)
    stop = args.stop if args.stop is not None else stop
    if stop is None:
        raise ParameterError("the system has no default stop time; give --stop.")
    if stop <= start:
        raise ParameterError(f"`--stop` must be after the start time {start}; got {stop}.")
    step = args.step if args.step is not None else _default_step(d)
    if step is None:
        raise ParameterError("no FMU of the system gives a default step size; give --step.")
    with OutputDir(args.out, RUN_SSP_FILES, force=args.force, last="summary.json") as out:
        trace = Master(d, step, t0=start).run(stop)
        trace.save_npz(out.staging / "trace.npz")
        trace.save_csv(out.staging / "trace.csv")
        write_json(out.staging / "summary.json", {
            "system": str(Path(args.path)), "start": start, "stop": stop, "step": step,
            "blocks": sorted(d.blocks), "t_reached": float(trace.t[-1]),
            "signals": sorted(trace.signals)})
    print(f"hycosim run-ssp: {Path(args.path).name}: t = {start:g} .. {stop:g} s, step "
          f"{step:g} s -> {args.out}")
    return 0
