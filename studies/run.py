"""``hycosim run``: one scenario, one controller; trace, summary and figures.

Every run ends with ``summary.json`` in ``--out``, whose ``status`` says how:

- ``ok`` - the run reached its duration and every agent kept control (exit 0);
- ``lost-control`` - it reached its duration but a vehicle lost control (exit 3):
  an attitude error, a yaw-rate runaway or a non-finite state; ``control`` says
  which agent, when and why and ``loss.vehicle`` lists them with their bounds (see
  :func:`studies.metrics.control_report`);
- ``lost-formation`` - every vehicle kept control but an agent left its slot
  (distance beyond ``formation.slot_error_limit``; exit 5): a slow but stable
  formation, listed in ``loss.formation``;
- ``failed`` - a block failed part-way; ``error`` names the block, the agent,
  the time and the message, and the trace up to the last completed step is
  kept (exit 1);
- ``interrupted`` - SIGINT or SIGTERM stopped the run at a step boundary;
  ``trace.npz`` ends at ``t_reached`` (exit 130 / 143). To exit promptly it
  skips the figures and every other ``--format`` (``Trace.load_npz(p).save_csv(q)``
  makes a CSV); a signal while the diagram is built ends the command at once,
  with only ``summary.json`` (``t_reached`` null).

The run folder also keeps what ran: ``scenario.toml``, the scenario as loaded
(defaults filled in, overrides applied, paths absolute), so that
``hycosim run FOLDER/scenario.toml`` runs it again bit for bit, and in
``summary.json`` the key ``provenance`` (hycosim's version, the command line,
the date, Python and the platform) and ``kernels`` (``"c"`` when the compiled
kernels ran, ``"numpy"`` when they could not be built, with a one-line notice).
Without ``--out`` each run gets a new folder ``runs/<scenario>-<date>-<time>``
(printed), and ``runs/latest`` points at it where the OS allows symbolic links.

The trace is written as ``trace.npz`` unless ``--format`` asks for more
(``--format npz,csv`` adds ``trace.csv`` with its ``.jumps.csv`` and
``.signals.json``; ``mat`` and ``parquet`` are the others).

A trace larger than :data:`STREAM_ABOVE_BYTES` (64 MiB: some 1000 agents over 3 s) is
streamed: written to ``trace.npz`` in chunks as the run goes, so the command's memory
does not grow with the flight's duration, and read back from the file for the summary
and the figures (``--stream always`` / ``never`` decide it instead); the summary's
``recording`` says ``streamed`` and the chunk's samples. The other formats read a
streamed trace whole.

Your own model (:mod:`studies.model`: a ``.py`` file with ``build(params)``, an
``.fmu``, an ``.ssp`` / ``.ssd``, or a model file) runs the same way, with the same
folder, statuses and exit codes: ``--set NAME=VALUE`` sets its parameters,
``summary.json`` holds its metrics, ``figures/overview.png`` its signals; the
formation's options (``--controller``, ``--plant``, ``--layout``, ``--animate``) are
refused for it.

Bad input (nothing run, nothing written) exits 2. The folder is written
through :class:`studies.output.OutputDir`: locked, never mixed with an
earlier run (``--force`` replaces one), every file renamed into place.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path

import numpy as np

from .output import OutputDir, link_latest, parse_formats, provenance, save_run, write_json
from .simulation import StopOnSignals, simulate_interruptible, simulate_isolated

__all__ = ["EXIT_CODES", "RUN_FILES", "STREAM_ABOVE_BYTES", "register"]

#: ``hycosim run --stream auto`` streams a trace larger than this (bytes) to disk.
STREAM_ABOVE_BYTES = 64 * 2**20

#: What ``hycosim run`` writes at the top of ``--out`` (a rerun replaces all of them).
RUN_FILES = ("summary.json", "scenario.toml", "trace.npz", "trace.csv", "trace.jumps.csv",
             "trace.signals.json",
             "trace.mat", "trace.parquet", "figures", "animation.gif")

#: Exit code of ``hycosim run`` per status (bad input exits 2; SIGTERM 143).
EXIT_CODES = {"ok": 0, "failed": 1, "lost-control": 3, "terminated": 4, "lost-formation": 5,
              "interrupted": 130}


def register(sub) -> None:
    from .cli import positive_int
    from .scenario import add_set_option, builtin_scenarios

    p = sub.add_parser("run", help="run a scenario",
                       description=__doc__.splitlines()[0].replace("``", ""),
                       epilog="exit status: 0 ok, 1 the run failed (partial trace kept), 2 bad "
                              "input, 3 a vehicle lost control (attitude, yaw rate, non-finite "
                              "state), 4 a block ended the run, 5 an agent left its slot while "
                              "every vehicle kept control, 130/143 interrupted by "
                              "SIGINT/SIGTERM (partial trace kept); summary.json says which.")
    p.add_argument("scenario", nargs="?", default="paper-noise",
                   help=f"built-in ({', '.join(builtin_scenarios())}) or a .toml file, e.g. "
                        f"the scenario.toml of an earlier run folder (default paper-noise); "
                        f"or your own model: a .py file with build(params) -> Diagram, an "
                        f".fmu, an .ssp/.ssd (docs/own_model.md)")
    from .controllers import kinds

    p.add_argument("--controller", choices=kinds(),
                   help="the attitude controller: sets controller.kind (default: the "
                        "scenario's)")
    p.add_argument("--plant", default=None,
                   help="python (the default), fmu (hycosim's own quadrotor FMU, built on "
                        "demand) or PATH.fmu (your co-simulation FMU; see the README)")
    p.add_argument("--duration", type=float, help="seconds of flight (default: the scenario's)")
    p.add_argument("--seed", type=int, help="the noise seed (default: the scenario's)")
    add_set_option(p)
    p.add_argument("--out", default=None,
                   help="output folder (default: a new folder runs/<scenario>-<date>-<time>, "
                        "with runs/latest pointing at it); locked while the run writes it, "
                        "and refused if it holds an earlier run, unless --force")
    p.add_argument("--force", action="store_true",
                   help="replace the results of an earlier run in --out")
    p.add_argument("--figures", choices=("overview", "all"), default="overview",
                   help="overview: one page, figures/overview.png (default); all: also the "
                        "positions, per-axis attitude errors, agent 0's torques and the modes")
    p.add_argument("--no-figures", action="store_true", help="write no figures/ (faster)")
    p.add_argument("--progress", action="store_true",
                   help="draw the progress bar on stderr also when it is not a terminal")
    p.add_argument("--layout", choices=("fleet", "agents"), default="fleet",
                   help="fleet: one block per stage for all agents (default); agents: one "
                        "block per stage and agent, the readable reference")
    p.add_argument("--format", default="npz",
                   help="comma-separated trace formats: npz, csv, mat, parquet (default "
                        "npz; e.g. npz,csv adds trace.csv; parquet needs hycosim[parquet])")
    p.add_argument("--record-every", type=positive_int(), default=None, metavar="K",
                   help="record every K-th step (and the last): a smaller trace for very "
                        "large runs; the rate metrics then need every step and are null "
                        "(overrides the scenario's output.record_every, default 1)")
    p.add_argument("--float32", action="store_true",
                   help="record the signals as float32 (half the trace's memory and file; "
                        "overrides the scenario's output.dtype)")
    p.add_argument("--stream", choices=("auto", "always", "never"), default="auto",
                   help="write the trace to trace.npz in chunks as the run goes, so memory "
                        "does not grow with the duration: auto (default) when it exceeds "
                        "64 MiB, always, or never (kept in memory)")
    p.add_argument("--animate", action="store_true",
                   help="also write OUT/animation.gif (see hycosim animate)")
    from .isolate import add_isolate_options

    add_isolate_options(p)
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    from hycosim.automaton.exceptions import ParameterError

    from .model import (
        dump_model,
        is_model,
        isolated_model_child,
        load_model,
        simulate_model_interruptible,
    )
    from .output import new_run_folder
    from .scenario import dump_scenario, load_scenario, parse_set, refuse_unread

    over = parse_set(args.set)
    model = is_model(args.scenario)
    if model:  # a user's model (studies.model): the formation's options do not apply
        _refuse_formation_options(args)
    if args.controller is not None:
        over["controller.kind"] = args.controller
    if args.duration is not None:
        over["duration"] = args.duration
    if args.seed is not None:
        over["seed"] = args.seed
    if args.plant == "python":
        over["plant.kind"] = "python"
    elif args.plant == "fmu":
        over.update({"plant.kind": "fmu", "plant.fmu": ""})
    elif args.plant is not None:
        if not args.plant.endswith(".fmu"):
            raise ParameterError(f"`--plant` must be python, fmu or a path ending in .fmu; "
                                 f"got {args.plant!r}.")
        over.update({"plant.kind": "fmu", "plant.fmu": args.plant})
    if args.record_every is not None:  # the flags override the scenario's [output]
        over["output.record_every"] = args.record_every
    if args.float32:
        over["output.dtype"] = "float32"
    formats = parse_formats(args.format)
    from .isolate import check_isolate_options

    check_isolate_options(args)
    if model:
        ms = load_model(args.scenario, over)
        name, text = ms.name, dump_model(ms)
    else:
        sc = load_scenario(args.scenario, over)
        refuse_unread(sc, parse_set(args.set))  # a key the run would drop without a word
        name, text = sc.name, dump_scenario(sc)
        if sc.plant.kind == "fmu" and sc.plant.fmu:
            from .isolate import check_fmu

            check_fmu(sc.plant.fmu)  # a truncated binary: one line here, not a SIGBUS
    fresh = args.out is None
    args.out = str(new_run_folder(name) if fresh else args.out)
    progress = args.progress or sys.stderr.isatty()
    # bad input found later (the diagram's checks) removes the folder again if it is new
    with StopOnSignals() as stop, OutputDir(args.out, RUN_FILES, force=args.force,
                                             last="summary.json", fresh=fresh) as out:
        (out.staging / "scenario.toml").write_text(text, encoding="utf-8")
        stop.on_hang = lambda signum: _hung(args, out, stop, signum, sc if not model else ms,
                                            formats, fresh)
        if not args.isolate:  # an FMU's exit() in this process: a failed run, exit 1
            stop.arm_exit(lambda: _hung(args, out, stop, None, sc if not model else ms,
                                        formats, fresh))
        if model and args.isolate:
            trace, summary, info = simulate_isolated(
                ms, None, "", args.timeout, progress, stop,
                child=(isolated_model_child, (ms, progress)))
        elif model:
            trace, summary, info = simulate_model_interruptible(ms, progress, stop)
        elif args.isolate:
            rec = {"record_every": sc.output.record_every, "record_dtype": sc.output.dtype,
                   **_stream_options(args, out)}
            trace, summary, info = simulate_isolated(sc, args.controller, args.layout,
                                                     args.timeout, progress, stop, rec)
        else:
            rec = {"record_every": sc.output.record_every, "record_dtype": sc.output.dtype,
                   **_stream_options(args, out)}
            trace, summary, info = simulate_interruptible(sc, args.controller, progress,
                                                          args.layout, stop, rec)
        stop.attach(None)  # from here a signal interrupts (the figures, say)
        kernels_why = _save(args, out, stop, trace, summary, info, formats)
        out.commit(complete=summary["status"] != "interrupted")
    if fresh:
        link_latest(Path(args.out))
    if kernels_why:
        print(f"hycosim run: notice: the compiled kernels were not used ({kernels_why}); "
              f"the numpy paths ran, several times slower.", file=sys.stderr)
    rc = _report(args, summary, stop.signum, out.kept_old)
    if summary.get("figures") == "interrupted":
        name = signal.Signals(stop.signum or signal.SIGINT).name
        print(f"hycosim run: interrupted by {name} while drawing the figures; the trace and "
              f"summary are saved in {args.out}, without figures", file=sys.stderr)
        return 128 + (stop.signum or signal.SIGINT)
    if args.animate and trace is not None and \
            summary["status"] in ("ok", "lost-control", "lost-formation", "terminated"):
        from .animate import animate_run

        print(f"animation: {animate_run(args.out, scenario=sc).path}")
    return rc


def _stream_options(args, out: OutputDir) -> dict:
    """The master's streaming options for ``--stream``: into the staging folder's
    ``trace.npz``, above :data:`STREAM_ABOVE_BYTES` (auto), always, or not at all."""
    mode = getattr(args, "stream", "auto")
    if mode == "never":
        return {}
    return {"stream_to": out.staging / "trace.npz",
            "stream_above": STREAM_ABOVE_BYTES if mode == "auto" else 0}


def _save(args, out: OutputDir, stop: StopOnSignals, trace, summary: dict, info,
          formats: tuple[str, ...]) -> str:
    """Write a run's results into ``out.staging``; why the compiled kernels were not used
    (empty if they were)."""
    if summary["status"] == "interrupted":
        summary["signal"] = signal.Signals(stop.signum or signal.SIGINT).name
    summary["provenance"] = provenance(getattr(args, "argv", None))
    summary["kernels"], kernels_why = _kernels()
    if trace is None:
        write_json(out.staging / "summary.json", summary)
        return kernels_why
    # a stopped run exits promptly: no figures, no CSV (its npz converts)
    done = summary["status"] in ("ok", "lost-control", "lost-formation", "terminated")
    formats = formats if summary["status"] != "interrupted" else ("npz",)
    try:
        save_run(out.staging, trace, summary, info,
                 figures=done and not args.no_figures and args.figures, formats=formats)
    except KeyboardInterrupt:
        if summary.get("figures") != "interrupted":
            raise  # before the trace was whole: nothing is kept
    finally:
        streamed = trace.meta.get("stream")
        if streamed is not None:
            from hycosim.automaton.trace_stream import release

            release(trace)  # its file's map closed: the folder's files can be moved
            if "npz" not in formats:  # streamed only to be read back: not a result
                Path(streamed["path"]).unlink(missing_ok=True)
    return kernels_why


def _hung(args, out: OutputDir, stop: StopOnSignals, signum: int | None, sc, formats,
          fresh) -> None:
    """From the signal-watching thread, the run stuck in a call that does not return (an
    FMU's hung ``doStep``): save the trace to the last completed step and an
    ``interrupted`` summary naming the block, print the line and end the process with
    128 + signum (the main thread stays in the call: ``os._exit``). With ``signum`` None,
    from the C library's ``exit()`` called in the run (an FMU's): a ``failed`` summary,
    exit 1."""
    import os

    from .simulation import exited_run, hung_run

    trace, summary = hung_run(stop, sc, signum) if signum else exited_run(stop, sc)
    rc = 128 + signum if signum else EXIT_CODES["failed"]
    try:
        _save(args, out, stop, trace, summary, None, formats)
        out.commit(complete=signum is None)
        out.close()
        if fresh:
            link_latest(Path(args.out))
        _report(args, summary, signum, out.kept_old)
    finally:
        sys.stderr.flush()
        sys.stdout.flush()
        os._exit(rc)


#: The options of ``hycosim run`` that only the formation's scenarios have, and their
#: defaults.
_FORMATION_OPTIONS = {"controller": None, "plant": None, "layout": "fleet", "animate": False}


def _refuse_formation_options(args) -> None:
    """A model run refuses the options that only the formation has (they would be
    ignored)."""
    from hycosim.automaton.exceptions import ParameterError

    for k, default in _FORMATION_OPTIONS.items():
        if getattr(args, k) != default:
            raise ParameterError(f"`--{k}` sets the formation's scenarios; the model "
                                 f"{args.scenario!r} has none (its parameters: --set NAME=VALUE).")


def _kernels() -> tuple[str | None, str]:
    """Whether the run's blocks ran compiled kernels (``"c"``, ``"numpy"``, None when none
    asked for one), and why not when they could not be built (empty when
    ``HYCOSIM_KERNEL=numpy`` asked for numpy)."""
    from hycosim.automaton.native import status

    st = status()
    if st["in_use"]:
        return "c", ""
    if st["disabled"]:
        return "numpy", ""
    if not st["libraries"]:
        return None, ""
    reasons = sorted({v["reason"] for v in st["libraries"].values() if v["reason"]})
    return "numpy", "; ".join(reasons) or "no working C compiler"


def _report(args, summary: dict, signum: int | None, kept_old: bool = False) -> int:
    """Print the outcome (a result line on stdout, any problem as one line on stderr);
    ``kept_old``: an interrupted ``--force`` left the earlier result in place."""
    status, err = summary["status"], sys.stderr
    for w in summary["warnings"]:
        print(f"hycosim run: warning: {w}", file=err)
    if status == "failed":
        first = summary["error"]["message"].splitlines()[0]
        kept = "no sample" if summary["t_reached"] is None else \
            f"partial trace to t = {summary['t_reached']:.6g} s"
        print(f"hycosim run: failed: {first} ({kept} in {args.out})", file=err)
        return EXIT_CODES["failed"]
    if status == "interrupted":
        name = summary["signal"]
        where = "before the first step; nothing ran" if summary["t_reached"] is None else \
            f"at t = {summary['t_reached']:.6g} s (partial trace in {args.out})"
        if summary.get("end") and summary["end"].get("reason") == "no return":  # hung
            where += f"; {summary['error']['message']}"
        elif summary["t_reached"] is None and summary.get("error"):  # an isolated run killed
            where = f"; {summary['error']['message']}; nothing saved but summary.json"
        if kept_old:  # nothing of this run was kept: the earlier one is still there
            where = (f"at t = {summary['t_reached']:.6g} s" if summary["t_reached"] is not
                     None else "before the first step") + \
                f"; the earlier result in {args.out} is kept (--force replaces it only with " \
                f"a complete run)"
        print(f"hycosim run: interrupted by {name} {where}", file=err)
        return 128 + (signum or signal.SIGINT)
    if "model" in summary:  # a user's model: its steps and where it went
        m = summary["metrics"] or {}
        print(f"{summary['model']} ({summary['kind']}): {summary['steps']} steps of "
              f"{summary['dt']:g} s in {summary['wall_time_s']:.2f} s; {len(m)} metrics in "
              f"summary.json\nwritten to {args.out}")
        if status == "terminated":
            end = summary["end"]
            print(f"hycosim run: terminated at t = {end['t']:.6g} s by block "
                  f"{end.get('block')!r}: {end['reason']}", file=err)
        return EXIT_CODES[status]
    m = summary["metrics"]
    print(f"{summary['scenario']} / {summary['controller']}: {summary['steps']} steps in "
          f"{summary['wall_time_s']:.2f} s; RMS position error "
          f"{_per_agent_text(m['rms_position_error_m'], 'm')}; "
          f"switches {len(summary['switches'])}; constraint violations "
          f"{m['constraint_violations']}; on a bound {100 * m['active_bound_share']:.1f} %"
          + ("" if not any(summary["bounds"].get("attitude_error", ())) else
             f"; state-bound violations {m['state_constraint_violations']}")
          + f"\nwritten to {args.out}")
    if status == "terminated":
        end = summary["end"]
        print(f"hycosim run: terminated at t = {end['t']:.6g} s by block {end.get('block')!r}: "
              f"{end['reason']}" + (f" ({end['message']})" if end.get("message") else ""),
              file=err)
    for kind, what in (("vehicle", "lost control"), ("formation", "left the formation")):
        lost = sorted(summary["loss"][kind], key=lambda c: c["t"])
        if lost:  # the first few by time; summary.json's `loss` lists every one
            more = f"; and {len(lost) - 5} more (summary.json: loss.{kind})" \
                if len(lost) > 5 else ""
            print(f"hycosim run: {what}: " + "; ".join(
                f"agent {c['agent']} at t = {c['t']:.6g} s ({c['reason']})" for c in lost[:5])
                + more, file=err)
    return EXIT_CODES[status]


#: Up to this many agents the result line lists every agent's RMS error; above, the
#: median and the worst agent (summary.json has them all).
REPORT_AGENTS = 8


def _per_agent_text(values: list, unit: str) -> str:
    """Per-agent values for the result line: each (to 3 decimals) up to
    :data:`REPORT_AGENTS` agents, else the median and the worst agent (non-finite counts
    as worst)."""
    v = np.array([np.inf if x is None else x for x in values], dtype=float)
    if len(v) <= REPORT_AGENTS:
        return f"{np.round(v, 3)} {unit}"
    worst = int(np.argmax(v))
    # np.median's value, sorted by hand: np.median imports numpy.ma (9 ms of the command)
    s, m = np.sort(v), len(v) // 2
    median = s[m] if len(v) % 2 else (s[m - 1] + s[m]) / 2
    return f"median {median:.3g} {unit}, worst {v[worst]:.3g} {unit} (agent {worst} of " \
           f"{len(v)})"
