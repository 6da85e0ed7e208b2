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
``--force`` replaces one), and, as ``hycosim run`` does, ``figures/overview.png``: one
panel per component with its numeric outputs against time (``--no-figures`` skips it). A run
that fails writes nothing (exit 1); bad input exits 2.
"""

from __future__ import annotations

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
    p.add_argument("--force", action="store_true", help="replace an earlier run's results")
    p.add_argument("--no-figures", action="store_true",
                   help="write no figures/overview.png (faster)")
    p.set_defaults(func=_run)


def parse_set(items: list[str]) -> dict[str, object]:
    """``["A.k=2", "B.name=x"]`` -> ``{"A.k": 2, "B.name": "x"}``: start values by the
    rules of the scenario's ``--set`` (:func:`studies.schema.parse_assignments`: a TOML
    value, else the text; NaN and inf refused), keys ``COMPONENT.VARIABLE``."""
    from .schema import parse_assignments

    return parse_assignments(items, form="COMPONENT.VARIABLE=VALUE", example="plant.k=2",
                             key_ok=lambda k: "." in k.strip(".") and not k.startswith("."))


def _run(args) -> int:
    from hycosim.automaton import Master
    from hycosim.automaton.exceptions import ParameterError, did_you_mean
    from hycosim.automaton.validate import positive_float
    from hycosim.components.fmi import read_ssp

    from .output import OutputDir, parse_formats, write_json

    if args.step is not None:
        positive_float("--step", args.step)
    formats = parse_formats(args.format)
    if Path(args.path).suffix.lower() == ".xml":
        from hycosim.components.fmi import read_osp

        if args.ssd is not None:
            raise ParameterError("`--ssd` chooses a description inside an .ssp archive; an "
                                 "OSP system structure is one file.")
        d = read_osp(args.path)
        for key, value in parse_set(args.set).items():
            name, _, var = key.partition(".")
            if name not in d.blocks:
                raise ParameterError(f"`--set`: {key!r} names no simulator"
                                     f"{did_you_mean(name, d.blocks)}.")
            d.blocks[name]._set_start(var, value)  # type: ignore[attr-defined]
    else:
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
    with OutputDir(args.out, RUN_SSP_FILES, force=args.force, last="summary.json") as out:
        outputs = [f"{n}.{p}" for n, b in d.blocks.items() for p in b.outputs]
        trace = Master(d, step, t0=start, scheme=scheme, initialization=args.initialization,
                       record=[*outputs, *(r for r in args.record if r not in outputs)]
                       ).run(stop)
        for fmt in formats:
            trace.save(out.staging / "trace", fmt)
        figure = None
        if not getattr(args, "no_figures", False):
            (out.staging / "figures").mkdir()
            overview(trace, Path(args.path).name).savefig(
                out.staging / "figures" / "overview.png", dpi=110)
            figure = "figures/overview.png"
        write_json(out.staging / "summary.json", {
            "system": str(Path(args.path)),
            "ssd": d.ssp.ssd,  # type: ignore[attr-defined]  # (read_ssp attaches the SSP)
            "start": start, "stop": stop,
            "step": step, "step_source": step_source, "scheme": scheme, "scheme_reason": why,
            "initialization": trace.meta.get("initialization"), "loops": trace.meta.get("loops"),
            "blocks": sorted(d.blocks), "t_reached": float(trace.t[-1]),
            "end": trace.meta.get("end"), "signals": sorted(trace.signals),
            "figures": figure})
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
