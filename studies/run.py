"""``hycosim run``: one scenario, one controller; trace, summary and figures.

Every run ends with ``summary.json`` in ``--out``, whose ``status`` says how:

- ``ok`` - the run reached its duration and every agent kept control (exit 0);
- ``lost-control`` - it reached its duration but a vehicle lost control (exit 3):
  an attitude error, a yaw-rate runaway or a non-finite state; ``control`` says
  which agent, when and why and ``loss.vehicle`` lists them with their bounds (see
  :func:`control_report`);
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

Bad input (nothing run, nothing written) exits 2. The folder is written
through :class:`studies.output.OutputDir`: locked, never mixed with an
earlier run (``--force`` replaces one), every file renamed into place.
"""

from __future__ import annotations

import re
import shutil
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from hycosim.automaton import Master, Trace
from hycosim.automaton.exceptions import ShapeError, SimulationError
from hycosim.components.quadrotor.plant import STATE_NAMES

from .output import OutputDir, write_json

if TYPE_CHECKING:
    from .builder import RunInfo
    from .scenario import Scenario

__all__ = ["ATTITUDE_ERROR_LIMIT_RAD", "EXIT_CODES", "LOSS_KINDS", "POSITION_ERROR_LIMIT_M",
           "RUN_FILES", "control_report", "disturbance_onset", "label_signals", "loss_summary",
           "own_fmu", "parse_formats", "register", "run_status",
           "save_run", "simulate_scenario", "simulate_seeds", "summarize", "yaw_rate_limit"]

#: Attitude error (any axis, wrapped to [-pi, pi)) beyond which an agent has lost control:
#: 20 deg. Every controlled built-in run stays below 0.016 rad (~1 deg), so this is 20 times
#: the worst seen, and the attitude controllers' linear hover model (Assumption 1) still
#: holds to 2 % there (sin x / x at 20 deg); beyond it the design assumptions are gone.
ATTITUDE_ERROR_LIMIT_RAD = float(np.radians(20.0))

#: Distance (m) of an agent from its slot (reference + offset) beyond which it is out of
#: the formation, the default of the scenario key ``formation.slot_error_limit``: 5 m, ten
#: times the largest slot error of the built-in runs (0.52 m, the healthy agents of
#: paper-fault) and more than the formation's spacing (1.4-2 m). A formation loss, not a
#: vehicle loss: the vehicle may fly well.
POSITION_ERROR_LIMIT_M = 5.0

#: The kinds of loss and the criteria of each (see :func:`control_report`).
LOSS_KINDS = {"vehicle": ("non-finite state", "attitude error", "yaw rate"),
              "formation": ("distance from slot",)}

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
                        f"the scenario.toml of an earlier run folder (default paper-noise)")
    p.add_argument("--controller", choices=("hybrid", "mpc", "tube", "pid", "pid-attitude"),
                   help="the attitude controller (default: the scenario's controller.kind)")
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
    p.add_argument("--animate", action="store_true",
                   help="also write OUT/animation.gif (see hycosim animate)")
    p.add_argument("--isolate", action="store_true",
                   help="simulate in a child process: an FMU that crashes, exits or hangs "
                        "fails the run with one line instead of taking hycosim with it")
    p.add_argument("--timeout", type=float, metavar="SECONDS",
                   help="with --isolate: wall-clock limit of the simulation (then killed)")
    p.set_defaults(func=_cli)


class _StopOnSignals:
    """While active, SIGINT and SIGTERM ask the attached master to stop at the next step
    boundary (the run then saves what it has) instead of killing the process; before a
    master is attached (the diagram is being built) they abort with KeyboardInterrupt."""

    def __init__(self):
        self.signum: int | None = None
        self.master: Master | None = None
        self._old: dict = {}

    def __enter__(self) -> _StopOnSignals:  # noqa: PYI034
        try:
            self._old = {s: signal.signal(s, self._handle) for s in (signal.SIGINT,
                                                                     signal.SIGTERM)}
        except ValueError:  # not the main thread: signals stay as they are
            self._old = {}
        return self

    def _handle(self, signum, frame) -> None:
        first, self.signum = self.signum is None, signum
        if self.master is not None:
            self.master.request_stop()
        elif first:
            raise KeyboardInterrupt

    def attach(self, master: Master | None) -> None:
        """Signals stop ``master`` at a step boundary; with None (after the run) they raise
        KeyboardInterrupt, once."""
        self.master = master

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def _cli(args) -> int:
    from hycosim.automaton.exceptions import ParameterError

    from .output import link_latest, new_run_folder, provenance
    from .scenario import dump_scenario, load_scenario, parse_set

    over = parse_set(args.set)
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
    if args.timeout is not None and (not args.isolate or not 0 < args.timeout < float("inf")):
        raise ParameterError(f"`--timeout` must be a number of seconds > 0, with --isolate; "
                             f"got {args.timeout}{'' if args.isolate else ' without --isolate'}.")
    sc = load_scenario(args.scenario, over)
    if sc.plant.kind == "fmu" and sc.plant.fmu:
        from .isolate import check_fmu

        check_fmu(sc.plant.fmu)  # a truncated binary: one line here, not a SIGBUS
    fresh = args.out is None
    args.out = str(new_run_folder(sc.name) if fresh else args.out)
    progress = args.progress or sys.stderr.isatty()
    # bad input found later (the diagram's checks) removes the folder again if it is new
    with _StopOnSignals() as stop, OutputDir(args.out, RUN_FILES, force=args.force,
                                             last="summary.json", fresh=fresh) as out:
        (out.staging / "scenario.toml").write_text(dump_scenario(sc), encoding="utf-8")
        rec = {"record_every": sc.output.record_every, "record_dtype": sc.output.dtype}
        if args.isolate:
            trace, summary, info = _simulate_isolated(sc, args, progress, stop, rec)
        else:
            trace, summary, info = _simulate_here(sc, args.controller, progress, args.layout,
                                                  stop, rec)
        if summary["status"] == "interrupted":
            summary["signal"] = signal.Signals(stop.signum or signal.SIGINT).name
        summary["provenance"] = provenance(getattr(args, "argv", None))
        summary["kernels"], kernels_why = _kernels()
        if trace is None:
            write_json(out.staging / "summary.json", summary)
        else:  # a stopped run exits promptly: no figures, no CSV (its npz converts)
            done = summary["status"] in ("ok", "lost-control", "lost-formation", "terminated")
            stop.attach(None)  # from here a signal interrupts (the figures, say)
            try:
                save_run(out.staging, trace, summary, info,
                         figures=done and not args.no_figures and args.figures,
                         formats=formats if summary["status"] != "interrupted" else ("npz",))
            except KeyboardInterrupt:
                if summary.get("figures") != "interrupted":
                    raise  # before the trace was whole: nothing is kept
    if fresh:
        link_latest(Path(args.out))
    if kernels_why:
        print(f"hycosim run: notice: the compiled kernels were not used ({kernels_why}); "
              f"the numpy paths ran, several times slower.", file=sys.stderr)
    rc = _report(args, summary, stop.signum)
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


def _simulate_here(sc: Scenario, controller, progress: bool, layout: str, stop: _StopOnSignals,
                   rec: dict | None = None):
    """simulate_scenario with the signals stopping the master; a signal while the diagram
    is built gives no trace and an ``interrupted`` summary. ``rec``: the recording
    options (``record_every``, ``record_dtype``)."""
    try:
        # a state that overflows is reported by the plant or the master's output check
        # (one line, with block and time); numpy's warnings about it would come first
        with np.errstate(over="ignore", invalid="ignore"):
            return simulate_scenario(sc, controller, progress=progress, layout=layout,
                                     on_master=stop.attach, **(rec or {}))
    except KeyboardInterrupt:  # while the diagram was being built: nothing ran
        return None, _no_trace(sc, "interrupted"), {}


def _no_trace(sc: Scenario, status: str, message: str | None = None) -> dict:
    return {"scenario": sc.name, "status": status, "t_reached": None,
            "error": None if message is None else {"message": message}, "control": [],
            "loss": {"vehicle": [], "formation": []}, "warnings": []}


def _isolated_child(sc: Scenario, controller, progress: bool, layout: str, rec: dict | None = None):
    """The child of ``hycosim run --isolate``: the run, its summary and the signal that
    stopped it (the info holds compiled kernels, which stay here)."""
    with _StopOnSignals() as stop:
        trace, summary, _ = _simulate_here(sc, controller, progress, layout, stop, rec)
    return trace, summary, stop.signum


def _simulate_isolated(sc: Scenario, args, progress: bool, stop: _StopOnSignals,
                       rec: dict | None = None):
    from .isolate import IsolatedRunDied, run_isolated

    fmu = f" (FMU {sc.plant.fmu or 'hycosim quadrotor'})" \
        if sc.plant.kind == "fmu" else ""
    try:
        trace, summary, signum = run_isolated(_isolated_child, sc, args.controller, progress,
                                              args.layout, rec, timeout=args.timeout,
                                              what=f"scenario {sc.name!r}")
    except IsolatedRunDied as exc:
        return None, _no_trace(sc, "failed", f"{exc}{fmu}"), {}
    except KeyboardInterrupt:
        stop.signum = stop.signum or signal.SIGINT
        return None, _no_trace(sc, "interrupted", f"the isolated run did not stop within "
                                                  f"a few seconds{fmu} and was killed"), {}
    stop.signum = stop.signum or signum
    return trace, summary, {}


def _report(args, summary: dict, signum: int | None) -> int:
    """Print the outcome (a result line on stdout, any problem as one line on stderr)."""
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
        if summary["t_reached"] is None and summary.get("error"):  # an isolated run killed
            where = f"; {summary['error']['message']}; nothing saved but summary.json"
        print(f"hycosim run: interrupted by {name} {where}", file=err)
        return 128 + (signum or signal.SIGINT)
    m = summary["metrics"]
    print(f"{summary['scenario']} / {summary['controller']}: {summary['steps']} steps in "
          f"{summary['wall_time_s']:.2f} s; RMS position error "
          f"{_per_agent_text(m['rms_position_error_m'], 'm')}; "
          f"switches {len(summary['switches'])}; constraint violations "
          f"{m['constraint_violations']}; on a bound {100 * m['active_bound_share']:.1f} %"
          + ("" if m.get("state_constraint_violations") is None else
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
    return f"median {np.median(v):.3g} {unit}, worst {v[worst]:.3g} {unit} (agent {worst} of " \
           f"{len(v)})"


def parse_formats(text: str) -> tuple[str, ...]:
    """``"npz,csv"`` -> ``("npz", "csv")``, each checked against :data:`automaton.trace.FORMATS`."""
    from hycosim.automaton.exceptions import ParameterError
    from hycosim.automaton.trace import FORMATS

    fmts = tuple(dict.fromkeys(f.strip().lower() for f in text.split(",") if f.strip()))
    bad = [f for f in fmts if f not in FORMATS]
    if not fmts or bad:
        raise ParameterError(f"`--format` must be a comma-separated list of {', '.join(FORMATS)}; "
                             f"got {text!r}.")
    if "parquet" in fmts:  # fail before the run, not after it
        from hycosim.automaton.trace import _optional

        _optional("pandas", "parquet")
        _optional("pyarrow", "parquet")
    return fmts


#: Component names and units of the signals ``simulate_scenario`` records per agent
#: (``{i}`` is the agent), as (names, units).
AGENT_SIGNALS = {
    "state": (STATE_NAMES, ("m",) * 3 + ("m/s",) * 3 + ("rad",) * 3 + ("rad/s",) * 3),
    "f_t": (("f_t",), ("N",)),
    "torque": (("tau1", "tau2", "tau3"), ("N m",) * 3),
    "torque_cmd": (("tau1_cmd", "tau2_cmd", "tau3_cmd"), ("N m",) * 3),
    "thrusts": (("T1", "T2", "T3", "T4"), ("N",) * 4),
    "attitude_ref": (("phi_ref", "theta_ref", "psi_ref"), ("rad",) * 3),
    "mode": (("mode",), ("",)),
}
#: Per-agent signals recorded only by some scenarios (the estimated rotor efficiencies of
#: ``controller.allocation = "estimated"``).
OPTIONAL_SIGNALS = {"eta_hat": (("eta1_hat", "eta2_hat", "eta3_hat", "eta4_hat"), ("",) * 4)}
REFERENCE_SIGNAL = (("ref.x", "ref.y", "ref.z", "ref.vx", "ref.vy", "ref.vz", "ref.ax", "ref.ay",
                     "ref.az"), ("m",) * 3 + ("m/s",) * 3 + ("m/s^2",) * 3)


def label_signals(trace: Trace, n_agents: int) -> None:
    """Make the formation's per-agent signals fleets of ``n_agents`` named ``agent{i}``
    (``trace["agent0.state"]``) and give their components names (column
    ``agent0.phi``) and units: one list per signal, not per agent."""
    trace.set_labels("reference", *REFERENCE_SIGNAL)
    optional = {k: v for k, v in OPTIONAL_SIGNALS.items() if k in trace.signals}
    for sig, (names, units) in {**AGENT_SIGNALS, **optional}.items():
        if trace.signals[sig].shape[1] != n_agents:
            raise ShapeError(f"`n_agents` must be the agents of signal {sig!r}, "
                             f"{trace.signals[sig].shape[1]}; got {n_agents}.")
        trace.set_fleet(sig, "agent{i}", names, units)


def simulate_scenario(sc: Scenario, controller: str | None = None, progress: bool | None = None,
                      layout: str = "fleet", *,
                      on_master: Callable[[Master], None] | None = None,
                      record_every: int | None = None, record_dtype: str | None = None):
    """Build and run the formation of ``sc``; returns (trace, summary, info).

    The trace holds the fleet signals ``state``, ``f_t``, ``torque``, ``thrusts``,
    ``attitude_ref``, ``torque_cmd`` (K, N, k) and ``mode`` (K, N), whatever the
    ``layout``, with views per agent: ``trace["agent3.state"]`` (see
    :meth:`automaton.trace.Trace.set_fleet`).
    A run that fails part-way does not raise: it returns its partial trace and a
    summary with ``status = "failed"`` and the ``error``; ``on_master`` is called
    with the :class:`Master` before it runs (to keep a handle for ``request_stop``);
    ``record_every`` and ``record_dtype`` thin and narrow the trace of a very large run
    (:class:`~automaton.master.Master`; the summary's ``recording`` says so; None: the
    scenario's ``output.record_every`` and ``output.dtype``).
    Bad input (the diagram cannot be built) raises.
    """
    runs, info = _simulate(sc, controller, progress, layout, on_master, None, record_every,
                           record_dtype)
    trace, summary = runs[0]
    return trace, summary, info


def simulate_seeds(sc: Scenario, seeds, controller: str | None = None,
                   progress: bool | None = None, *,
                   on_master: Callable[[Master], None] | None = None):
    """Run the formation of ``sc`` for every seed of ``seeds`` at once, as one fleet
    of independent copies (Monte Carlo in one run; see ``build(seeds=...)``).

    Returns a list of ``(trace, summary)``, one per seed, each as
    :func:`simulate_scenario` would give for ``sc`` with that seed (a test checks
    1e-9), and the info of the batch. ``wall_time_s`` of each summary is the
    batch's wall time over the number of seeds. A failure anywhere fails the batch:
    every summary is ``failed`` with the error (its ``agent`` names the copy's agent).
    """
    runs, info = _simulate(sc, controller, progress, "fleet", on_master, list(seeds))
    return runs, info


def _simulate(sc, controller, progress, layout, on_master, seeds, record_every=None,
              record_dtype=None):
    from .builder import build

    record_every = sc.output.record_every if record_every is None else record_every
    record_dtype = sc.output.dtype if record_dtype is None else record_dtype

    diagram, info = build(sc, controller=controller, layout=layout, seeds=seeds,
                          plant_blocks=fmu_plant if sc.plant.kind == "fmu" else None)
    master = Master(diagram, sc.dt, record=info.record, progress=progress,
                    record_every=record_every, record_dtype=record_dtype)
    if on_master is not None:
        on_master(master)
    wall = time.perf_counter()
    error = None
    try:
        trace = master.run(sc.duration)
    except SimulationError as exc:
        trace, error = exc.trace, exc
    wall = time.perf_counter() - wall
    topo, offsets, n = info.base
    seeds = info.seeds
    out = []
    for r, seed in enumerate(seeds):
        rows = slice(r * n, (r + 1) * n)
        tr = _agent_trace(trace, layout, n, rows, len(seeds) > 1)
        label_signals(tr, n)
        sc_r = sc if len(seeds) == 1 else replace(sc, seed=seed)
        info_r = info if len(seeds) == 1 else replace(info, topology=topo, offsets=offsets,
                                                      rows=rows,
                                                      law=info.law and _static_log(topo, trace))
        summary = summarize(sc_r, tr, info_r, wall / len(seeds))
        summary["end"] = trace.meta.get("end")
        if error is not None:
            summary["status"], summary["error"] = "failed", _error_report(error, layout, n)
        elif trace.meta.get("stopped"):
            summary["status"] = "interrupted"
        elif summary["end"] and summary["end"]["reason"] not in ("completed", "stop requested"):
            summary["status"] = "terminated"  # a block (an FMU) asked to end the run early
        out.append((tr, summary))
    return out, info


def _agent_trace(trace: Trace, layout: str, n: int, rows: slice, copy: bool) -> Trace:
    """The fleet trace of agents ``rows`` of a run (a copy of a batch, or the run): the
    signals of :data:`AGENT_SIGNALS` as (K, n, k) arrays, ``mode`` (K, n) the switch's mode
    (-1 without one). The per-agent layout's recordings are stacked into the same arrays."""
    tr = trace if not copy else Trace(trace.t, {"reference": trace.signals["reference"]},
                                      meta=dict(trace.meta))
    K = len(trace.t)
    names = [*AGENT_SIGNALS, *(k for k in OPTIONAL_SIGNALS
                               if (k if layout == "fleet" else f"agent0.{k}") in trace.signals)]
    if layout == "fleet":
        for name in names:
            if name != "mode":
                tr.signals[name] = trace.signals[name][:, rows] if copy else \
                    trace.signals[name]
        mode = trace.modes.get("ctrl")
        if copy and mode is not None:
            tr.modes["ctrl"] = mode[:, rows]
            tr.jump_counts["ctrl"] = trace.jump_counts["ctrl"][:, rows]
            tr.mode_names["ctrl"] = trace.mode_names["ctrl"]
            tr.jumps = [type(j)(j.block, j.t, j.j, j.edge, j.source, j.target, j.guard,
                                j.instance - rows.start) for j in trace.jumps
                        if j.instance is not None and rows.start <= j.instance < rows.stop]
        mode = None if mode is None else mode[:, rows]
    else:
        for name in names:
            if name != "mode":
                tr.signals[name] = np.stack([trace.signals.pop(f"agent{i}.{name}")
                                             for i in range(n)], axis=1)
        # a switch for one agent is a family of one: (K, 1)
        modes = [trace.modes.get(f"ctrl{i}") for i in range(n)]
        mode = None if modes[0] is None else \
            np.stack([m.reshape(K, -1)[:, 0] for m in modes], axis=1)
    # in the recording's float type: a float32 trace keeps its modes as float32 too
    dtype = tr.signals["state"].dtype if tr.signals["state"].dtype.kind == "f" else float
    tr.signals["mode"] = mode.astype(dtype) if mode is not None else np.full((K, n), -1.0, dtype)
    return tr


def _static_log(topo, trace: Trace):
    """A stand-in for the consensus law of one copy: the fixed topology, logged at t0."""
    from types import SimpleNamespace

    from hycosim.components.formation.graph import TopologyLog

    log = TopologyLog()
    if len(trace.t):
        log.record(float(trace.t[0]), topo)
        log.record(float(trace.t[-1]), topo)
    return SimpleNamespace(log=log)


def _error_report(exc: SimulationError, layout: str, n: int | None = None) -> dict:
    """The error of a failed run: message, time, block, port, and the agent: the row of the
    fault's index in a fleet's (N, k) port, or the number the per-agent layout puts at the
    end of block (``ctrl2``) or port (``plant.state2``) names."""
    block, port = exc.block, exc.port
    if layout == "fleet":
        agent = exc.index[0] if exc.index is not None and len(exc.index) == 2 else None
        if agent is not None and n:  # the agent within its copy of a batch
            agent = agent % n
    else:
        m = re.search(r"(\d+)$", block or "") or re.search(r"(\d+)$", port or "")
        agent = int(m.group(1)) if m else None
    return {"message": str(exc), "type": type(exc).__name__, "t": exc.t, "block": block,
            "port": port, "agent": agent}


#: The [plant] keys that name FMU variables: (kind for the unit check, allowed causalities).
_FMU_KEYS = {"fmu_thrusts": ("thrusts", ("input",)), "fmu_states": ("states", ("output",)),
             "fmu_noise": ("noise", ("input",)), "fmu_disturbance": ("disturbance", ("input",)),
             "fmu_initial_states": ("initial_states", ("parameter", "input")),
             "fmu_parameters": ("parameters", ("parameter", "input"))}


def own_fmu(fmi: int) -> Path:
    """hycosim's quadrotor FMU for FMI ``fmi``, built on first use into the user cache
    (``$XDG_CACHE_HOME/hycosim/fmus/<hash>/``, else ``~/.cache``), never into the installed
    package: the hash covers its C sources and generated tables, so a changed model gets
    its own build. Where the cache cannot be written it is built into a temporary folder
    that lives as long as the process."""
    import hashlib
    import os

    from hycosim.automaton.exceptions import ParameterError
    from hycosim.components.quadrotor.native import SOURCE_DIR
    from hycosim.fmus import build, generate
    from hycosim.fmus.models import MODELS

    here = Path(build.__file__).parent
    spec = MODELS["quadrotor"]
    h = hashlib.sha256(f"fmi{fmi}".encode())
    for text in (*generate.c_tables(spec), {2: generate.md2, 3: generate.md3}[fmi](spec)):
        h.update(text.encode())
    for d in (here / "common", here / "models" / "quadrotor", Path(SOURCE_DIR)):
        for f in sorted(d.glob("*.[ch]")):
            h.update(f.name.encode() + f.read_bytes())
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    folder = Path(base) / "hycosim" / "fmus" / h.hexdigest()[:16]
    target = folder / f"quadrotor-fmi{fmi}.fmu"
    if target.is_file():
        return target
    try:
        return build.build_fmu(fmi, folder)
    except ParameterError:  # the cache cannot be written: a folder of this process
        import atexit
        import tempfile

        tmp = tempfile.mkdtemp(prefix="hycosim-fmu-")
        atexit.register(shutil.rmtree, tmp, ignore_errors=True)
        return build.build_fmu(fmi, tmp)


def fmu_plant(sc: Scenario, params, x0, array_ports: bool = False):
    """The formation's plant as N FMU instances (our quadrotor FMU by default).

    Before the run the mapping is checked (missing variables, declared units)
    and, unless ``plant.fmu_check`` is false, the hover-trim check of
    :func:`components.quadrotor.fmu_fleet.check_hover_trim` runs on one
    instance; each names the scenario key to fix.
    """
    from hycosim.components.fmi.block import read_description
    from hycosim.components.quadrotor.fmu_fleet import (
        FMUFleet,
        check_fmu_units,
        check_fmu_variables,
        check_hover_trim,
    )

    p = sc.plant
    path = p.fmu
    if not path:
        path = own_fmu(p.fmu_version)
    own = {k: getattr(params, k) for k in ("m", "Ixx", "Iyy", "Izz", "l", "C", "t_max", "g")} \
        if not p.fmu else {}
    start = {**own, **p.fmu_parameters}
    mapped = {k: list(start) if k == "fmu_parameters" else getattr(p, k) for k in _FMU_KEYS}
    key = {k: f"scenario key `plant.{k}`" for k in _FMU_KEYS}
    md, name = read_description(path), f"the FMU {Path(path).name!r}"
    check_fmu_variables(md, {key[k]: (mapped[k], c) for k, (_, c) in _FMU_KEYS.items()}, name)
    check_fmu_units(md, {key[k]: (kind, mapped[k]) for k, (kind, _) in _FMU_KEYS.items()}, name)
    fleet = FMUFleet("plant", path, sc.formation.agents, params, x0,
                     thrusts=p.fmu_thrusts, states=p.fmu_states, noise=p.fmu_noise,
                     disturbance=p.fmu_disturbance, initial_states=p.fmu_initial_states,
                     parameters=start, array_ports=array_ports)
    if p.fmu_check:
        check_hover_trim(path, params, thrusts=p.fmu_thrusts, states=p.fmu_states,
                         initial_states=p.fmu_initial_states, noise=p.fmu_noise,
                         disturbance=p.fmu_disturbance, parameters=start, dt=sc.dt,
                         where={"thrusts": key["fmu_thrusts"], "states": key["fmu_states"],
                                "initial_states": "`plant.fmu_initial_states`",
                                "mass": "scenario key `plant.m`"})
    return fleet


def _tube_report(info) -> dict | None:
    """The mRPI set and the tightening of the tube (all agents share the design)."""
    tube = info.tube
    if tube is None:
        return None
    Z = tube.Z
    return {"s": Z.s, "alpha": Z.alpha, "eps": Z.eps, "Z_box_half_widths": Z.box().tolist(),
            "input_margin_Nm": np.atleast_1d(tube.kz).tolist(),
            "rate_margin_Nm": np.atleast_1d(tube.kdz).tolist(),
            "w_bar": tube.w_bar.tolist()}


def _worst_case_report(sc: Scenario, info: RunInfo) -> dict | None:
    """W's worst case (``disturbance.vertex``): its vertex and switching frequency."""
    if not sc.disturbance.vertex:
        return None
    from .builder import vertex_frequencies

    return {"amplitude_rad_per_s2": list(sc.disturbance.tube_noise_bound),
            "frequency_Hz": vertex_frequencies(sc, info.params).tolist(),
            "start_s": sc.disturbance.vertex_start}


def summarize(sc: Scenario, trace: Trace, info: RunInfo, wall: float) -> dict:
    """The run summary: status, control per agent, warnings, metrics, switches, solver.

    ``status`` is ``"ok"``, ``"lost-control"`` or ``"lost-formation"`` here
    (:func:`simulate_scenario` sets ``"failed"`` and ``"interrupted"``); ``metrics`` is
    None for a trace of fewer than two samples.
    """
    n, dt = sc.formation.agents, sc.dt
    with np.errstate(all="ignore"):  # a diverged run has inf metrics: they become null
        control = control_report(trace, info)
        loss = loss_summary(control)
        metrics = _metrics(sc, trace, info) if len(trace.t) >= 2 else None
    switches = []
    names = {c.name: i for i, c in enumerate(info.controllers)}
    for j in trace.jumps:
        if j.block in names:
            agent = j.instance if info.layout == "fleet" else names[j.block]
            switches.append({"agent": agent, "t": round(j.t, 10), "from": j.source,
                             "to": j.target})
    every = int(trace.meta.get("record_every", 1))
    # each sample but the last stands for the `every` steps up to the next one
    tube_time = _floats(np.sum((trace["mode"][:-1] == 1) * np.diff(trace.t)[:, None], axis=0)
                        if every > 1 else np.count_nonzero(trace["mode"][:-1] == 1, axis=0) * dt)
    from .builder import solver_counts
    tb, db = info.torque_bounds, info.dtorque_bounds
    plant = sc.plant.kind if sc.plant.kind == "python" else \
        f"fmu:{Path(sc.plant.fmu).name or 'quadrotor-fmi%d.fmu' % sc.plant.fmu_version}"
    return {"scenario": sc.name, "controller": info.controller, "plant": plant,
            "status": run_status(loss), "loss": loss,
            "t_reached": float(trace.t[-1]) if len(trace.t) else None, "error": None,
            "control": control, "warnings": _warnings(sc, trace, info),
            "seed": sc.seed, "agents": n, "dt": dt, "duration_s": sc.duration,
            "steps": int(round((trace.t[-1] - trace.t[0]) / dt)) if len(trace.t) else 0,
            "wall_time_s": wall,
            "bounds": {"torque_Nm": tb.tolist(), "dtorque_Nm": db.tolist()},
            "metrics": metrics,
            "switches": switches, "time_in_tube_s": tube_time,
            "topologies": info.law.log.summary() if info.law is not None else [],
            "tube": _tube_report(info),
            "worst_case": _worst_case_report(sc, info),
            "layout": info.layout,
            "recording": {"every": every, "dtype": trace.meta.get("record_dtype", "float64"),
                          "samples": len(trace.t)},
            "solver": solver_counts(info.controllers, info.rows)}


def _floats(a) -> list:
    """``a.tolist()`` with every non-finite number None (strict JSON), in one pass."""
    a = np.asarray(a, dtype=float)
    bad = ~np.isfinite(a)
    if not bad.any():
        return a.tolist()
    o = a.astype(object)
    o[bad] = None
    return o.tolist()


def _sumsq(v: np.ndarray) -> np.ndarray:
    """Sum of squares over the last (short) axis: einsum, as numpy's reductions over an
    axis of 3 cost some ten times more."""
    return np.einsum("...c,...c->...", v, v)


def _all_last(mask: np.ndarray) -> np.ndarray:
    """``mask.all(axis=-1)`` for a short last axis, as element-wise ands."""
    out = mask[..., 0].copy()
    for c in range(1, mask.shape[-1]):
        out &= mask[..., c]
    return out


def _any_last(mask: np.ndarray) -> np.ndarray:
    """``mask.any(axis=-1)`` for a short last axis, as element-wise ors."""
    out = mask[..., 0].copy()
    for c in range(1, mask.shape[-1]):
        out |= mask[..., c]
    return out


def _metrics(sc: Scenario, trace: Trace, info: RunInfo) -> dict:
    """The run's metrics, over the (K, N, k) fleet signals, a block of agents (and of
    agent pairs) at a time: vectorised, with temporaries of a block's size, not the
    trace's."""
    off, topo = info.offsets, info.topology
    r = trace["reference"]
    X, A, tau_all = trace["state"], trace["attitude_ref"], trace["torque_cmd"]
    K, n = X.shape[:2]
    onset = disturbance_onset(sc)
    late = trace.t >= onset - 1e-9
    if not late.any():  # the run ends before the disturbance: nothing after the onset
        late = None
    tb, db = info.torque_bounds, info.dtorque_bounds
    rate_bound = not info.controller.startswith("pid")  # the PID has no rate bound
    # a thinned trace (record_every > 1) has no step-to-step differences: no rate metrics
    rates = int(trace.meta.get("record_every", 1)) == 1
    out = {k: np.empty(n) for k in ("pos", "att", "tau", "dtau", "pos_late", "att_late")}
    max_tau, max_dtau = np.empty((n, 3)), np.empty((n, 3))
    viol = active = state_viol = 0
    # the MPC family's state bounds (controller.angle_bound, rate_bound; 0 = none)
    c = sc.controller
    xb = np.array(list(c.angle_bound) + list(c.rate_bound), dtype=float)
    xb = None if not xb.any() else np.where(xb > 0, xb, np.inf)
    # agents per block: temporaries of ~2 MB, which malloc reuses; of 32 MB each is a fresh
    # mmap, and its first touch (page faults) cost more than the arithmetic
    step = max(1, 2 ** 18 // max(1, K * 3))
    for a in range(0, n, step):
        b = slice(a, min(n, a + step))
        e2 = _sumsq(X[:, b, :3] - r[:, None, :3] - off[b])  # (K, block)
        a2 = _sumsq(X[:, b, 6:9] - A[:, b])
        out["pos"][b], out["att"][b] = np.sqrt(e2.mean(axis=0)), np.sqrt(a2.mean(axis=0))
        if late is not None:
            out["pos_late"][b] = np.sqrt(e2[late].mean(axis=0))
            out["att_late"][b] = np.sqrt(a2[late].mean(axis=0))
        # The hard bounds constrain the controller's input (the commanded torque); with a
        # rotor fault the applied torque (torque) differs from it on purpose.
        tau = tau_all[:, b]
        dtau = np.diff(tau, axis=0)
        atau, adtau = np.abs(tau), np.abs(dtau)
        max_tau[b], max_dtau[b] = atau.max(axis=0), adtau.max(axis=0)
        # control effort: RMS of the commanded torque and of its rate (N m/s), all axes
        out["tau"][b] = np.sqrt(_sumsq(tau).mean(axis=0))
        out["dtau"][b] = np.sqrt(_sumsq(dtau / sc.dt).mean(axis=0))
        viol += int(np.count_nonzero(_any_last(atau > tb + 1e-9)))
        # a bound is active where the command sits on it (to 1e-6 of the bound)
        on = _any_last(atau[1:] >= tb * (1 - 1e-6))
        if rate_bound and rates:
            viol += int(np.count_nonzero(_any_last(adtau > db + 1e-9)))
            on |= _any_last(adtau >= db * (1 - 1e-6))
        active += int(np.count_nonzero(on))
        if xb is not None and rates:  # xi as the controller saw it (AttitudeError's)
            e = X[:, b, 6:9] - A[:, b]
            e[..., 2] = (e[..., 2] + np.pi) % (2 * np.pi) - np.pi
            de = X[1:, b, 9:12] - np.diff(A[:, b], axis=0) / sc.dt
            state_viol += int(np.count_nonzero(_any_last(np.abs(e[1:]) > xb[:3] + 1e-9) |
                                               _any_last(np.abs(de) > xb[3:] + 1e-9)))
    I, J = topo.edge_pairs()
    ferr2 = 0.0
    cv = -np.inf
    for a in range(0, max(len(I), 1), step):
        i, j = I[a:a + step], J[a:a + step]
        D = X[:, i, :3] - X[:, j, :3]
        ferr2 += float(np.sum(_sumsq(D - (off[i] - off[j]))))  # the slots' errors
        dist = np.sqrt(_sumsq(D))
        cv = max(cv, float(np.max(np.std(dist, axis=0) / np.mean(dist, axis=0))))
    return {"rms_position_error_m": _floats(out["pos"]),
            "rms_attitude_error_rad": _floats(out["att"]),
            "max_abs_torque_Nm": _floats(max_tau),
            "max_abs_dtorque_Nm": _floats(max_dtau) if rates else None,
            "constraint_violations": viol, "active_bound_steps": active,
            # agent-steps with a command on a bound, of all agent-steps after the first
            "active_bound_share": active / max(1, (K - 1) * n),
            # agent-steps whose attitude error left the state bounds (null: none set)
            "state_constraint_violations": None if xb is None or not rates else state_viol,
            "rms_torque_Nm": _floats(out["tau"]),
            "rms_torque_rate_Nm_per_s": _floats(out["dtau"]) if rates else None,
            "disturbance_onset_s": onset,
            "rms_position_error_after_onset_m": None if late is None else
            _floats(out["pos_late"]),
            "rms_attitude_error_after_onset_rad": None if late is None else
            _floats(out["att_late"]),
            "formation_rms_error_m": float(np.sqrt(ferr2 / (K * len(I)))),
            "inter_agent_distance_cv": cv}


def disturbance_onset(sc: Scenario) -> float:
    """When the first disturbance or fault of ``sc`` starts (s); 0 without any."""
    d = sc.disturbance
    starts = [getattr(d, f"{k}_start") for k, v in (("noise", d.noise_sigma),
                                                    ("constant", d.constant),
                                                    ("sine", d.sine_amplitude),
                                                    ("vertex", [d.vertex])) if any(v)]
    starts += [f.t_start for f in sc.fault if f.eta < 1.0]
    return float(min(starts, default=0.0))


def yaw_rate_limit(info: RunInfo) -> float:
    """The yaw rate (rad/s) from which even the full yaw torque bound cannot stop the yaw
    within :data:`ATTITUDE_ERROR_LIMIT_RAD`: sqrt(2 (tau_z,max / Izz) limit); above it the
    yaw has run away. 0.74 rad/s for the x500 (healthy built-in runs stay below 0.01)."""
    return float(np.sqrt(2.0 * info.torque_bounds[2] / info.params.Izz
                         * ATTITUDE_ERROR_LIMIT_RAD))


def control_report(trace: Trace, info: RunInfo) -> list[dict]:
    """Per agent: whether control was kept (DESIGN D16) and, if not, when and why.

    Two kinds of loss, each at its first sample past its bound: ``vehicle`` - the
    state is non-finite, the attitude error exceeds :data:`ATTITUDE_ERROR_LIMIT_RAD`
    or the yaw rate exceeds :func:`yaw_rate_limit`; ``formation`` - the distance from
    the slot exceeds ``info.slot_error_limit`` (the scenario key
    ``formation.slot_error_limit``, default :data:`POSITION_ERROR_LIMIT_M`).

    The criteria are evaluated over the (K, N, k) fleet signals a block of agents at a
    time (vectorised); only the agents that lost control get a Python step.

    Returns
    -------
    list of dict, one per agent
        ``agent``; ``kept`` (neither kind of loss), ``lost_at_s`` and ``reason`` (the
        first loss of either kind); ``vehicle`` and ``formation``: None while kept,
        else ``{"t", "reason", "threshold", "unit"}`` of that kind's first loss.
    """
    off = np.asarray(info.offsets, dtype=float)
    n = len(off)
    X, A = _fleet_signal(trace, "state", n), _fleet_signal(trace, "attitude_ref", n)
    r = trace["reference"][:, :3]
    yaw_max = yaw_rate_limit(info)
    slot_max = float(info.slot_error_limit)
    # (kind, criterion, bound, unit); the attitude error per axis, so the reason names the
    # axis that was lost
    tests = (("vehicle", "non-finite state", None, ""),
             ("vehicle", "attitude error (roll)", ATTITUDE_ERROR_LIMIT_RAD, "rad"),
             ("vehicle", "attitude error (pitch)", ATTITUDE_ERROR_LIMIT_RAD, "rad"),
             ("vehicle", "attitude error (yaw)", ATTITUDE_ERROR_LIMIT_RAD, "rad"),
             ("vehicle", "yaw rate", yaw_max, "rad/s"),
             ("formation", "distance from slot", slot_max, "m"))
    K = X.shape[0]
    first = np.full((n, len(tests)), -1, dtype=np.int64)  # first sample past the bound
    value = np.zeros((n, len(tests)))  # the value there
    step = max(1, 2 ** 18 // max(1, K * 3))  # agents per block: temporaries of ~2 MB
    for a in range(0, n, step):
        b = slice(a, min(n, a + step))
        x = X[:, b]
        d = x[..., 6:9] - A[:, b]
        e = np.abs(d)  # (K, block, 3), wrapped to [0, pi] where it is larger (rare)
        wrap = e > np.pi
        if wrap.any():
            e[wrap] = np.abs((d[wrap] + np.pi) % (2 * np.pi) - np.pi)
        vals = (None, e[..., 0], e[..., 1], e[..., 2], np.abs(x[..., 11]),
                np.sqrt(_sumsq(x[..., :3] - r[:, None] - off[b])))
        for c, ((_, _, bound, _), val) in enumerate(zip(tests, vals, strict=True)):
            bad = ~_all_last(np.isfinite(x)) if val is None else val > bound
            hit = bad.any(axis=0)
            if hit.any():
                k = np.argmax(bad, axis=0)
                first[b, c] = np.where(hit, k, -1)
                if val is not None:
                    value[b, c] = val[k, np.arange(val.shape[1])]
    t = trace.t
    out = [{"agent": i, "kept": True, "lost_at_s": None, "reason": None, "vehicle": None,
            "formation": None} for i in range(n)]
    for i in np.flatnonzero((first >= 0).any(axis=1)).tolist():
        rec = out[i]
        events = []
        for kind in LOSS_KINDS:
            hits = [(int(first[i, c]), name if bound is None else
                     f"{name} {value[i, c]:.5g} > {bound:.5g} {unit}", bound, unit)
                    for c, (knd, name, bound, unit) in enumerate(tests)
                    if knd == kind and first[i, c] >= 0]
            if not hits:
                continue
            k = min(h[0] for h in hits)
            why = ", ".join(h[1] for h in hits if h[0] == k)
            bound, unit = next((h[2], h[3]) for h in hits if h[0] == k)
            rec[kind] = {"t": float(t[k]), "reason": why, "threshold": bound, "unit": unit}
            events.append((k, why))
        k = min(ev[0] for ev in events)
        rec.update(kept=False, lost_at_s=float(t[k]),
                   reason=", ".join(w for kk, w in events if kk == k))
    return out


def _fleet_signal(trace: Trace, name: str, n: int) -> np.ndarray:
    """Signal ``name`` of ``n`` agents as (K, n, k): the fleet signal, or the per-agent
    signals ``agent{i}.name`` stacked."""
    v = trace.signals.get(name)
    if v is not None and v.ndim == 3 and v.shape[1] == n:
        return v
    return np.stack([trace[f"agent{i}.{name}"] for i in range(n)], axis=1)


def loss_summary(control: list[dict]) -> dict:
    """The losses of :func:`control_report` by kind: ``{"vehicle": [...], "formation":
    [...]}``, each entry ``{"agent", "t", "reason", "threshold", "unit"}``."""
    return {kind: [{"agent": c["agent"], **c[kind]} for c in control if c.get(kind)]
            for kind in LOSS_KINDS}


def run_status(loss: dict) -> str:
    """``lost-control`` if a vehicle lost control, else ``lost-formation`` if an agent
    left its slot, else ``ok``."""
    return "lost-control" if loss["vehicle"] else "lost-formation" if loss["formation"] \
        else "ok"


def _warnings(sc: Scenario, trace: Trace, info: RunInfo) -> list[str]:
    """Physically meaningless configurations the run went through."""
    law, out = info.law, []
    if law is None or not law.log.sequence or len(trace.t) == 0:
        return out
    # time spent in a topology without a single edge: nobody sees anybody
    seq = law.log.sequence
    ends = [t for t, _ in seq[1:]] + [float(trace.t[-1])]
    alone = [(t0, t1) for (t0, key), t1 in zip(seq, ends, strict=True) if not key]
    if alone:
        total = sum(t1 - t0 for t0, t1 in alone)
        out.append(f"`formation.sensing_range` = {sc.formation.sensing_range!r} m "
                   f"isolates every agent for {total:.6g} s of the run (first from t = "
                   f"{alone[0][0]:.6g} s): no agent sees a neighbour, so the followers fly "
                   f"without the formation law's coupling.")
    return out


def save_run(out: Path, trace: Trace, summary: dict, info: RunInfo,
             figures: bool | str = "overview", formats: tuple[str, ...] = ("npz",)) -> None:
    """Write the trace in ``formats`` (``trace.npz``, ``trace.csv`` with its
    ``.jumps.csv`` and ``.signals.json``, ``trace.mat``, ``trace.parquet``), the
    figures (``"overview"``, ``"all"`` or False: see :func:`studies.figures.run_figures`;
    True means the overview) and, last, ``summary.json`` (strict JSON) into the folder
    ``out``. For a
    folder that is locked, never mixed and filled atomically, write into
    :class:`studies.output.OutputDir`'s ``staging`` (as ``hycosim run`` does).

    The trace is written before the figures, so a ``KeyboardInterrupt`` while they
    are drawn (``hycosim run`` raises it for SIGINT and SIGTERM) leaves the trace and
    ``summary.json`` (with ``"figures": "interrupted"``, no figures) and propagates."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for fmt in formats:
        trace.save(out / "trace", fmt)
    if figures:
        from .figures import plt, run_figures

        try:
            run_figures(out / "figures", trace, summary, info,
                        "overview" if figures is True else figures)
        except KeyboardInterrupt:  # a signal while drawing: the run is kept, the figures not
            plt().close("all")
            shutil.rmtree(out / "figures", ignore_errors=True)
            summary["figures"] = "interrupted"
            write_json(out / "summary.json", summary)
            raise
    write_json(out / "summary.json", summary)
