"""``hycosim study paper``: the paper's claims C1-C8 judged on frontiers.

For each regime (paper-noise, paper-bounds, paper-bursts) every architecture - MPC only,
tube-MPC only, the hybrid, a PD on the error, the attitude PID, the PID cascade, a
clipped LQR - and the switching laws (the paper's error guard, a guard on predicted
constraint activity, one on the disturbance estimate, a random time share as the null)
runs over its tuning grid on paired seeds (:mod:`studies.paper.plan`), on the sweep
machinery; the runs behind the paper's figures run here with their traces and event
logs, and the fault envelope under noise against its three analytic limits
(:mod:`studies.paper.fault`, within a budget: ``--fault``). Writes ``runs.csv`` and
``runs.parquet`` (one row per run), ``events.csv``, ``claims.json`` (recomputable from
the table alone), ``frontiers.json``, ``switching.json``, ``fault_envelope.json``, the
figures, ``REPORT.md`` and ``report.html`` (one self-contained page with the noisy run's
animation). ``--quick``: fewer seeds and grid points, the same figures.
``hycosim study fault`` runs the fault envelope alone in its full form.

SIGINT or SIGTERM stops the study within seconds at its runs' boundaries (a run under way
is dropped, whatever its workers do) and keeps every finished run in
``OUT/.study-resume``, which ``kill -9`` leaves too; ``--resume`` finishes the study with
the rows an uninterrupted one gives. Results already in ``--out`` are replaced
(``--force``) only by a complete study.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import plan

if TYPE_CHECKING:
    from hycosim.studies.scenario import Scenario

__all__ = ["FAULT_FILES", "STUDY_FILES", "WORK", "StudyInterrupted", "register", "run_fault",
           "run_study"]


def register(sub) -> None:
    from hycosim.studies.scenario import add_set_option

    p = sub.add_parser("study", help="reproduce a study (paper)",
                       description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("name", choices=("paper", "fault", "tune", "challenge"),
                   help="the study to run: paper (the whole study), fault (the fault envelope "
                        "alone, in its full form: 20 seeds, 60 s after the fault, eta to 1e-3), "
                        "tune (every frontier by search on training seeds, into "
                        "OUT/tunings.toml), challenge (a hand tuner's attack on one stored "
                        "frontier on the study's seeds: --regime R --arch A, into "
                        "OUT/challenge_R_A.json)")
    p.add_argument("--out", default=None,
                   help="output folder (default runs/paper-study, runs/fault-envelope)")
    p.add_argument("--force", action="store_true",
                   help="replace the results of an earlier study in --out (only once the new "
                        "one is complete), or start an interrupted one anew")
    p.add_argument("--resume", action="store_true",
                   help="paper only: finish the study interrupted in --out (its options are "
                        "the interrupted study's), running only the runs it had not finished")
    p.add_argument("--duration", type=float, default=None,
                   help="override the duration (s); paper only (fault: its --fault budget "
                        "sets the time after the fault)")
    p.add_argument("--quick", action="store_true",
                   help=f"{len(plan.QUICK_SEEDS)} seeds and fewer grid points (same figures)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes of the frontier sweeps, or of the fault envelope's runs "
                        "with fault (default: the CPU count)")
    p.add_argument("--dask", default=None,
                   help="run the frontier sweeps on Dask: a scheduler address or 'local' "
                        "(paper only)")
    add_set_option(p)
    p.add_argument("--fault", choices=("study", "full", "quick"), default=None,
                   help="the fault envelope's budget (studies/paper/fault.py BUDGETS); default: "
                        "study for paper, full for fault, quick with --quick")
    p.add_argument("--budget", choices=("full", "quick"), default=None,
                   help="tune only: the search budget (studies/paper/tune.py BUDGETS; default "
                        "full, quick with --quick)")
    p.add_argument("--regime", action="append", default=None,
                   help="tune: a regime to search (repeatable; default all); challenge: the "
                        "regime")
    p.add_argument("--arch", action="append", default=None,
                   help="tune: an architecture to search (repeatable; default all); "
                        "challenge: the architecture")
    p.add_argument("--tunings", default=None,
                   help="challenge only: the tunings file whose frontier to attack (default "
                        "the study's, studies/paper/tunings.toml)")
    p.set_defaults(func=_cli)


def _tune_cli(args, sets: dict) -> int:
    from .tune import tune

    out = Path(args.out or "runs/tune")
    res = tune(out, regimes=args.regime, archs=args.arch,
               budget=args.budget or ("quick" if args.quick else "full"),
               workers=args.workers, dask=args.dask, sets=sets,
               progress=lambda line: print(line, file=sys.stderr, flush=True))
    m = res["meta"]
    print(f"tunings: {out / 'tunings.toml'} ({m['wall_s']:.0f} s, {m['cpu_s']:.0f} s CPU in "
          f"worker processes); to make them the study's, copy the file to "
          f"studies/paper/tunings.toml")
    return 0


def _challenge_cli(args) -> int:
    from hycosim.automaton.exceptions import ParameterError

    from .challenge import challenge

    for opt in ("regime", "arch"):
        if len(getattr(args, opt) or ()) != 1:
            raise ParameterError(f"`study challenge` needs exactly one `--{opt}`; got "
                                 f"{getattr(args, opt)!r}.")
    out = Path(args.out or "runs/challenge")
    res = challenge(out, args.regime[0], args.arch[0],
                    tunings=Path(args.tunings) if args.tunings else None,
                    workers=args.workers,
                    progress=lambda line: print(line, file=sys.stderr, flush=True))
    b = res["best"]
    print(f"regime {res['regime']}, {res['arch']}: {res['evaluated']} tunings on seeds "
          f"{res['seeds'][0]}-{res['seeds'][-1]} ({res['wall_s']:.0f} s, {res['cpu_s']:.0f} s "
          f"CPU in worker processes); {res['beating']} beat the frontier by more than 2 % in "
          f"both error and effort; best margin "
          + ("-" if b is None else f"{100 * res['best_margin']:+.2f} % "
             f"(effort {b['x']:.4g}, error {b['y']:.4g}: "
             f"{plan.tuning_label(b['tuning'])})"))
    if res["confirmed_margin"] is not None:
        print(f"the {len(res['confirmed'])} best run again on seeds {res['confirm_seeds'][0]}-"
              f"{res['confirm_seeds'][-1]}, which nothing was chosen on: best margin there "
              f"{100 * res['confirmed_margin']:+.2f} %")
    print(f"report: {out / ('challenge_%s_%s.json' % (res['regime'], res['arch']))}")
    return 0


def _cli(args) -> int:
    from hycosim.studies.scenario import parse_set

    sets = parse_set(args.set)
    _refuse_foreign(args)
    if args.name == "tune":
        return _tune_cli(args, sets)
    if args.name == "challenge":
        return _challenge_cli(args)
    if args.name == "fault":
        _refuse_for_fault(args)
        res = run_fault(Path(args.out or "runs/fault-envelope"), force=args.force,
                        budget=args.fault or ("quick" if args.quick else "full"),
                        workers=args.workers, sets=sets)
        for e in res["envelopes"]:
            tag = "none" if e["eta_min"] is None else f"{e['eta_min']:.4g}"
            print(f"{e['label']}, rotor {e['rotor']}: smallest surviving eta {tag}")
        print(f"report: {Path(args.out or 'runs/fault-envelope') / 'fault_envelope_noise.json'}")
        return 0
    try:
        claims = run_study(Path(args.out or "runs/paper-study"), duration=args.duration,
                           force=args.force, quick=args.quick, workers=args.workers,
                           dask=args.dask, fault=args.fault, sets=sets,
                           argv=getattr(args, "argv", None), resume=args.resume)
    except StudyInterrupted as exc:
        print(f"hycosim study: {exc}", file=sys.stderr)
        return 128 + exc.signum
    from .report import verdict_line

    for c in claims:  # one line each; REPORT.md has everything measured
        print(f"{c['id']}: {'HOLDS' if c['holds'] else 'DOES NOT HOLD'} - {verdict_line(c)}")
    out = Path(args.out or "runs/paper-study")
    print(f"report: {out / 'REPORT.md'} (one page: {out / 'report.html'})")
    return 0


#: Options that only some studies take.
_ONLY = {"budget": ("tune",), "regime": ("tune", "challenge"), "arch": ("tune", "challenge"),
         "fault": ("paper",), "tunings": ("challenge",)}


def _refuse_foreign(args) -> None:
    """An option of another study is refused, not ignored (``--fault`` is also fault's)."""
    from hycosim.automaton.exceptions import ParameterError

    for opt, owners in _ONLY.items():
        if getattr(args, opt) is not None and args.name not in owners and not (
                opt == "fault" and args.name == "fault"):
            whose = " and ".join(f"`study {o}`" for o in owners)
            raise ParameterError(f"`--{opt}` is not supported by `study {args.name}` (it is "
                                 f"{whose}'s); drop it; got {getattr(args, opt)!r}.")
    if args.resume and args.name != "paper":
        raise ParameterError(f"`--resume` is not supported by `study {args.name}` (it finishes "
                             f"an interrupted `study paper`); drop it.")
    given = [o for o, v in (("--set", args.set), ("--dask", args.dask),
                            ("--quick", args.quick), ("--force", args.force)) if v]
    if args.name == "challenge" and given:
        raise ParameterError(f"`study challenge` takes only --regime, --arch, --tunings, "
                             f"--out and --workers (it runs the stored frontier's own "
                             f"scenario on the study's seeds); got {', '.join(given)}.")
    if args.name in ("tune", "challenge") and args.duration is not None:
        raise ParameterError(f"`--duration` is not supported by `study {args.name}` (it runs "
                             f"the regimes' own flights, which the study reports on); got "
                             f"{args.duration:g}.")


def _refuse_for_fault(args) -> None:
    """``study fault`` has no use for ``--dask`` (its runs are local worker processes) or
    ``--duration`` (its budget fixes each run's time after the fault): refuse them rather
    than run without them."""
    from hycosim.automaton.exceptions import ParameterError

    from .fault import BUDGETS

    if args.dask is not None:
        raise ParameterError(f"`--dask` is not supported by `study fault` (its runs use local "
                             f"worker processes, --workers); run the frontier study "
                             f"(`study paper --dask`) with --dask or drop it; got "
                             f"{args.dask!r}.")
    if args.duration is not None:
        after = ", ".join(f"{k} {b['after']:g} s" for k, b in BUDGETS.items())
        raise ParameterError(f"`--duration` is not supported by `study fault` (each run lasts "
                             f"its --fault budget's time after the fault: {after}); choose a "
                             f"budget with --fault or drop it; got {args.duration:g}.")


#: What the study writes at the top of its folder (a rerun with force replaces all of them).
STUDY_FILES = ("runs", "sweeps", "figures", "runs.csv", "runs.parquet", "events.csv",
               "events.parquet",
               "claims.json", "frontiers.json", "switching.json", "search.json",
               "fault_envelope.json",
               "provenance.json",
               "animation.gif", "report.html", "REPORT.md")


#: The study's work in ``--out`` until it is complete: the files it has written (the
#: finished runs among them) and, in :data:`BOOK`, its options and the records a resumed
#: study reads (:class:`studies.output.OutputDir`'s kept staging folder).
WORK = ".study-resume"
#: Inside :data:`WORK`: the options (``study.json``), the finished detail runs' records
#: (``details/``) and fault envelope runs (``fault_runs.jsonl``); dropped at the commit.
BOOK = ".book"


class StudyInterrupted(KeyboardInterrupt):
    """The study stopped on a signal, its finished runs kept in ``OUT/.study-resume``:
    the message says how many and how to finish it; ``signum`` is the signal."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum

    def __str__(self) -> str:
        return str(self.args[0])


def run_study(out: Path, duration: float | None = None, force: bool = False, *,
              quick: bool = False, workers: int | None = None, dask: str | None = None,
              fault: str | None = None, sets: dict | None = None,
              argv: list[str] | None = None, resume: bool = False) -> list[dict]:
    """Run the study into ``out`` (locked, committed atomically; see studies.output) and
    return its claims. ``fault``: the fault envelope's budget (default ``study``,
    ``quick`` with ``quick``). ``sets``: scenario overrides (``--set``, dotted keys) for
    every run, beneath each run's own tuning and ``duration``; refused before any run if a
    scenario of the study does not take them. ``argv``: the command line, for
    ``provenance.json``.

    SIGINT and SIGTERM (in the main thread) stop the study at its runs' boundaries
    within seconds: :class:`StudyInterrupted`, every finished run kept in ``out/``
    :data:`WORK`. ``resume`` finishes that study (its options are the interrupted one's:
    those given here must agree) running only what it had not finished; without it a
    folder holding an interrupted study is refused, and ``force`` starts it anew.
    """
    from hycosim.studies.output import OutputDir
    from hycosim.studies.sweep import StopRequest

    if dask is not None and dask != "local":  # before any run ('' is no address)
        from hycosim.studies.sweep.execute import check_dask_address

        dask = check_dask_address(dask)
    stop = StopRequest()
    sets = dict(sets or {})
    given: dict[str, Any] = {"quick": quick, "duration": duration, "set": sets,
                             "fault": fault if resume else (fault or ("quick" if quick
                                                                      else "study"))}
    if not resume:
        _check_sets(sets)
    od = OutputDir(out, STUDY_FILES, force=force or resume, last="REPORT.md", staging=WORK)
    guard = _Signals(stop, lambda signum: _hung(od, stop, signum))
    try:
        with guard, od:
            opts = _open_work(od, given, force, resume)
            claims = _run_study(od.staging, opts["duration"], opts["quick"], workers, dask,
                                opts["fault"], opts["set"], argv, stop=stop, guard=guard,
                                resume=resume)
            guard.settle()  # from here a signal waits: the commit is quick
            _drop(od.staging / BOOK)
            return claims
    except KeyboardInterrupt as exc:
        if isinstance(exc, StudyInterrupted) or not od.staging.exists():
            raise
        stop.set()
        raise StudyInterrupted(_interrupted_text(od, stop.signum), stop.signum
                               or signal.SIGINT) from None
    finally:
        stop.close()


def _open_work(od, given: dict, force: bool, resume: bool) -> dict:
    """The options of the study in ``od`` (opened): ``given``, written to the record of a
    new study; with ``resume`` the interrupted study's (those given must agree). A folder
    holding an interrupted study is refused without ``resume`` or ``force`` (which clears
    it)."""
    import shutil

    from hycosim.automaton.atomic import write_text
    from hycosim.automaton.exceptions import ParameterError

    record = od.staging / BOOK / "study.json"
    where = f"`--out` {str(od.path)!r}"
    rec = None
    if record.is_file():
        try:
            rec = json.loads(record.read_text())
            rec["options"]["quick"], rec["options"]["fault"]  # noqa: B018 - its shape
        except (OSError, ValueError, KeyError, TypeError):
            raise ParameterError(f"{where}: the record of its interrupted study "
                                 f"({WORK}/{BOOK}/study.json) is damaged; pass --force to start "
                                 f"the study anew.") from None
    if rec is not None and not resume:
        if not force:
            raise ParameterError(f"{where} holds an interrupted study ({_finished(od.staging)} "
                                 f"in {WORK}); pass --resume to finish it, or --force to start "
                                 f"anew.")
        shutil.rmtree(od.staging)
        od.staging.mkdir()
        rec = None
    if resume:
        if rec is None:
            raise ParameterError(f"`--resume`: {where} holds no interrupted study to finish "
                                 f"(no {WORK} there); run the study without --resume.")
        opts = rec["options"]
        for name, value in given.items():
            if value not in (None, False, {}) and value != opts[name]:
                shown = {"set": "--set", "quick": "--quick", "duration": "--duration",
                         "fault": "--fault"}[name]
                raise ParameterError(f"`--resume`: `{shown}` must be the interrupted study's "
                                     f"({opts[name]!r}) or left out; got {value!r}.")
        if od._previous() and not (force or rec.get("force")):
            raise ParameterError(f"{where} holds the results of an earlier study besides the "
                                 f"interrupted one; pass --force to replace them.")
        _check_sets(opts["set"])
        return opts
    for stale in od.staging.iterdir():  # a study killed before it recorded anything
        _drop(stale)
    (od.staging / BOOK).mkdir()
    write_text(record, json.dumps({"options": given, "force": force}, indent=2))
    return given


def _drop(path: Path) -> None:
    import shutil

    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _finished(work: Path) -> str:
    """What an interrupted study in ``work`` finished, in words."""
    runs = 0
    for store in (work / "sweeps").glob("*/runs.jsonl"):
        with contextlib.suppress(OSError):
            runs += store.read_bytes().count(b"\n")
    for rec in (work / BOOK / "details").glob("*.json"):
        with contextlib.suppress(OSError, ValueError):
            runs += len(json.loads(rec.read_text())["rows"])
    fault = 0
    with contextlib.suppress(OSError):
        fault = (work / BOOK / "fault_runs.jsonl").read_bytes().count(b"\n")
    return f"{runs} runs and {fault} fault envelope runs finished"


def _interrupted_text(od, signum: int | None) -> str:
    name = signal.Signals(signum or signal.SIGINT).name
    old = od._previous() - {".hycosim-files"}
    return (f"interrupted by {name}; {_finished(od.staging)} are kept in "
            f"{od.staging}: `hycosim study paper --out {od.path} --resume` finishes the study"
            + (f" (the earlier study in {od.path} is kept until then)" if old else ""))


def _hung(od, stop, signum: int) -> None:
    """A signal the main thread did not answer (stuck in a native call: an FMU plant's
    doStep): say what is kept (the work folder holds every finished run already) and
    end the process; its workers end with it (they watch it)."""
    stop.set(signum)
    with contextlib.suppress(Exception):
        sys.stderr.write(f"\nhycosim study: {_interrupted_text(od, signum)}; a run did not "
                         f"return within {_Signals.GRACE_S:g} s of the signal and was "
                         f"dropped\n")
        sys.stderr.flush()
    os._exit(128 + signum)


class _Signals:
    """SIGINT and SIGTERM while the study runs: the stop request is set (the sweeps' pools
    and the fault envelope's runs stop at once), a detail run under way stops at its next
    step boundary (:meth:`attach`) and is dropped, and elsewhere the main thread gets
    ``KeyboardInterrupt``, once, so that every ``with`` unwinds.

    The signal is also taken outside the interpreter's main loop (a wakeup file
    descriptor watched by a thread, :class:`studies.simulation.SignalWatch`):
    when the study has not ended :attr:`GRACE_S` after it (the main thread stuck in a
    native call that never returns, an FMU plant's doStep), the thread calls
    ``on_hang(signum)``, which ends the process; the finished runs are on disk already.
    """

    #: Seconds the study has, after a signal, to end on its own.
    GRACE_S = 3.0

    def __init__(self, stop, on_hang: Callable[[int], None]):
        self.stop, self.on_hang = stop, on_hang
        self.master: Any = None
        self._settled = False  # the study is complete: a signal waits for its commit
        self._ended = threading.Event()
        from hycosim.studies.simulation import SignalWatch

        self._signals = SignalWatch(self._handle, self._on_signal, "hycosim-study-signals")

    def __enter__(self) -> _Signals:
        self._signals.__enter__()
        return self

    def attach(self, master) -> None:
        """A detail run's master (a signal stops it at a step boundary), or None after it."""
        self.master = master
        if master is not None and self.stop.is_set():
            master.request_stop()

    def settle(self) -> None:
        """The study is complete: a signal from here neither raises nor ends the process
        (the commit that follows takes a moment)."""
        self._settled = True

    def _handle(self, signum, frame) -> None:
        first = not self.stop.is_set()
        self.stop.set(signum)
        master = self.master
        if master is not None:
            master.request_stop()
        elif first and not self._settled:
            raise KeyboardInterrupt

    def _on_signal(self, signum: int) -> None:
        """The watching thread's part: stop everything, and end a study that has not ended
        within the grace."""
        self.stop.set(signum)
        master = self.master
        if master is not None:
            master.request_stop()
        if not self._ended.wait(self.GRACE_S) and not self._settled:
            self.on_hang(signum)

    def __exit__(self, *exc) -> None:
        self._ended.set()
        self._signals.__exit__(*exc)


def _check_sets(sets: dict) -> None:
    """Load every scenario of the study with ``sets``: a key no scenario takes (or a
    value of the wrong type), or one that no run of the study reads (an FMU plant's key
    for the Python plant, say: :func:`studies.scenario.unread_keys`), raises
    ParameterError naming it, before anything runs."""
    from hycosim.studies.scenario import load_scenario, refuse_unread, unread_keys

    if sets:
        scs = [load_scenario(scen, sets) for scen in sorted(
            {s for _, s, _, _ in plan.DETAIL} | {s for s, _ in plan.REGIMES.values()}
            | {"paper-fault"})]
        # a key no run of the study reads (whatever its scenario and controller) is refused
        kinds = tuple(dict.fromkeys(a.kind for a in plan.archs()))
        unread = set(sets)
        for sc in scs:
            unread &= set(unread_keys(sc, sets, kinds))
        if unread:
            refuse_unread(scs[0], sorted(unread), kinds=kinds)


#: What ``hycosim study fault`` writes.
FAULT_FILES = ("fault_envelope_noise.json", "fig_fault_envelope_noise.png")


def run_fault(out: Path, force: bool = False, budget: str = "full",
              workers: int | None = None, sets: dict | None = None) -> dict:
    """The fault envelope alone (:func:`studies.paper.fault.fault_experiment`) into
    ``out``, locked and committed like the study, its configurations on ``workers``
    processes (default: the CPU count)."""
    from hycosim.studies.output import OutputDir

    from .fault import fault_experiment

    with OutputDir(out, FAULT_FILES, force=force, last="fault_envelope_noise.json") as od, \
            _side_process(workers) as pool, _halted_on_error(None, pool):
        return fault_experiment(od.staging, budget=budget, pool=pool, sets=sets)


def _run_study(out: Path, duration, quick: bool, workers, dask, fault: str, sets: dict,
               argv, *, stop=None, guard: _Signals | None = None, resume: bool = False
               ) -> list[dict]:
    from hycosim.automaton.progress import progress
    from hycosim.studies.figures import plt
    from hycosim.studies.output import provenance, write_json

    from .challenge import stored_challenges
    from .claims import compute_table, convergence_table, failed_runs, judge
    from .compute import Phases, cpu_seconds, pids_cpu_s, pool_pids, study_record
    from .fault import BUDGETS, expected_cost, fault_experiment
    from .figures import _figures, convergence_figure
    from .report import write_reports
    from .runs import _nmpc_rows, planned_work, run_all, write_table

    seeds = plan.QUICK_SEEDS if quick else plan.SEEDS
    t0, cpu0 = time.perf_counter(), time.process_time()
    phases = Phases()
    # the CPU counted from here on; from the command line (argv), the process's own start
    # too (the interpreter, the imports, the options): it exists for the study. Called from
    # a longer-lived process, what it did before is not the study's.
    base = cpu_seconds()
    if argv is not None:
        base -= cpu0
        phases.add("start-up: imports, options (this process)", cpu0)
    main0 = time.thread_time()
    runs, cost = planned_work(quick, duration, sets)
    fault_cost = expected_cost(fault)
    book = out / BOOK
    book.mkdir(exist_ok=True)
    with progress(_Work.SCALE, "study paper", "work unit") as shown, \
            ThreadPoolExecutor(1) as waiter, \
            _side_process(1) as side, _side_process(2) as fault_pool, \
            _halted_on_error(stop, side, fault_pool):
        # the runs, the fault envelope's configurations, the NMPC, the figures and report
        bar = _Work(shown, runs,
                    cost + sum(c["total"] for c in fault_cost.values()) + _NMPC_S + _START_S
                    + _REPORT_S)
        bar.expect_fault(fault_cost)
        bar.last_rotor = max(BUDGETS[fault]["rotors"])
        per = {a.key: sum(len(plan.cases(r, a.key, quick)) for r in plan.REGIMES)
               for a in plan.archs()}
        n_nmpc = per.pop("nmpc", 0)  # on its own seeds (plan.NMPC)
        bar.write(f"study paper: {sum(per.values())} tunings over {len(plan.REGIMES)} regimes "
                  f"x {len(seeds)} seeds on the sweep machinery"
                  + (f" and the NMPC's {n_nmpc} on {len(plan.nmpc_seeds(quick))}"
                     if n_nmpc else "")
                  + f", {len(plan.DETAIL)} detail runs")
        if resume:
            bar.write(f"study paper: resuming, {_finished(out)} are kept")
        # independent of every other run: the fault envelope (its configurations side by
        # side, a thread here waiting on them) and the NMPC of Fig. 4 in processes of their
        # own, beside the sweeps' pool and the detail runs here; the envelope's finished
        # runs are remembered (a resumed study takes them from there)
        envelope_job = waiter.submit(fault_experiment, None, budget=fault,
                                     pool=_Remembered(fault_pool, book / "fault_runs.jsonl"),
                                     sets=sets, on_point=bar.fault_run,
                                     on_envelope=bar.fault_done)
        nmpc = side.submit(_nmpc_run, _nominal(duration, sets))
        bar.update(0, note="started", cost=_START_S)
        phases.add("start: the plan, the pools (this process's main thread)",
                   time.thread_time() - main0)
        anim: list[Future] = []

        def on_detail(key, d):  # the animation as soon as its run is saved, not at the end
            if key == "noise":
                anim.append(side.submit(_animation, out, d["sc"]))

        rows, events, details = run_all(out, quick=quick, duration=duration, workers=workers,
                                        dask=dask, bar=bar, sets=sets, stop=stop,
                                        on_master=None if guard is None else guard.attach,
                                        book=book, phases=phases, on_detail=on_detail)
        details["nmpc"] = nmpc.result()
        bar.update(0, note="NMPC (Fig. 4)", cost=_NMPC_S)
        envelope = envelope_job.result()
        # the fault envelope's workers are free now: they draw the frontier figures
        phases.add("fault envelope workers (start-up, the runs)",
                   pids_cpu_s(pool_pids(fault_pool)))
        fault_cpu = phases.cpu_s["fault envelope workers (start-up, the runs)"]
        with phases("tables and verdicts (this process's main thread)"):
            rows += _nmpc_rows(details["nmpc"])
            write_table(out, rows)
            write_table(out, events, "events")
            claims, tables, switching, family = judge(rows)
            search = {"meta": plan.stored().get("meta", {}), "family": family,
                      "convergence": convergence_table(rows), "failed": failed_runs(rows),
                      "compute": compute_table(rows), "challenges": stored_challenges()}
        (out / "figures").mkdir(exist_ok=True)
        with phases("figures (this process's main thread)"):
            fronts = [fault_pool.submit(_frontier_figure, out / "figures", rows, r)
                      for r in plan.REGIMES]
            _figures(out / "figures", details, envelope)
            convergence_figure(plt(), out / "figures", plan.stored())
            for f in fronts:
                f.result()
        phases.add("frontier figures (the fault envelope's workers)",
                   pids_cpu_s(pool_pids(fault_pool)) - fault_cpu)
        write_json(out / "claims.json", claims)
        write_json(out / "frontiers.json", _jsonable(tables))
        write_json(out / "switching.json", _jsonable(switching))
        write_json(out / "search.json", _jsonable(search))
        write_json(out / "fault_envelope.json", envelope)
        animation = anim[0].result()
        phases.add("NMPC, animation (their worker)", pids_cpu_s(pool_pids(side)))
        prov = {**provenance(argv), "quick": quick, "duration": duration, "fault": fault,
                "set": sets, "resumed": resume,
                "compute": study_record(rows, envelope, fault, sets, duration,
                                        time.perf_counter() - t0, base,
                                        phases=phases.record())}
        write_json(out / "provenance.json", prov)
        with phases("report (this process's main thread)"):
            write_reports(out, claims, tables, switching, events, envelope,
                          _fault_note(details, envelope), len(seeds), quick, prov, rows,
                          (animation, "paper-noise, hybrid controller: each quadrotor "
                           "drawn with its attitude and coloured by its mode (MPC / TUBE), "
                           "its trail, its slot, the graph edges and the leader's "
                           "reference."), search)
        bar.update(0, note="figures and report", cost=_REPORT_S)
    # the whole study, its pools ended: provenance.json gets the total as well
    phases.add("other threads of this process (the sweeps' and the fault envelope's "
               "drivers, the row stores, progress)",
               time.process_time() - time.thread_time())
    total = study_record(rows, envelope, fault, sets, duration, time.perf_counter() - t0,
                         base, "every process of the study, start to end",
                         phases=phases.record())
    write_json(out / "provenance.json", {**prov, "compute_total": total})
    sys.stderr.write(f"study paper: {len(rows)} runs in {time.perf_counter() - t0:.0f} s "
                     f"({_cpu(cpu0)}; {total['cpu_us_per_agent_step']:.3g} us of CPU per "
                     f"agent-step over {total['agent_steps']:.4g})\n")
    return claims


#: Expected CPU seconds of the NMPC of Fig. 4 (in its own process), of the start (five
#: processes spawned and importing, the designs; counted as done once the jobs are
#: submitted, so that the first rate is not the start's) and of the figures and the report
#: at the end, which run alone: counted twice, as a 2-core machine's wall time.
_NMPC_S, _START_S, _REPORT_S = 2.0, 4.0, 12.0


class _Work:
    """The study's progress in expected CPU seconds done, not in runs: a frontier sweep's
    run costs a fraction of a detail run's and the fault envelope's lost runs many times
    one (runs.run_cost, fault.expected_cost), so an ETA over runs reads minutes off in the
    first seconds. Shown as :attr:`SCALE` work units; thread-safe (the sweeps and the
    fault envelope report from threads of their own)."""

    SCALE = 1000

    def __init__(self, bar, runs: int, cost: float):
        import threading

        self.bar, self.runs, self.cost = bar, runs, max(cost, 1e-9)
        self.done_runs, self.done_cost, self.shown = 0, 0.0, 0
        self._lock = threading.RLock()
        self.fault_cost: dict = {}
        self.fault_shown: dict = {}
        self.last_rotor = 0

    def update(self, runs: int, note: str | None = None, cost: float = 0.0) -> None:
        with self._lock:
            self.done_runs += runs
            self.done_cost += cost
            n = min(round(self.done_cost / self.cost * self.SCALE), self.SCALE) - self.shown
            self.shown += n
            self.bar.update(n, note=f"{self.done_runs}/{self.runs} runs: {note}")

    def write(self, message: str) -> None:
        self.bar.write(message)

    def expect_fault(self, cost: dict) -> None:
        """The fault envelope's expected costs (fault.expected_cost)."""
        self.fault_cost, self.fault_shown = cost, dict.fromkeys(cost, 0.0)

    def fault_run(self, label: str, rotor: int, point: dict) -> None:
        one = self.fault_cost.get(label, {"run": 0.0})["run"]
        with self._lock:
            self.fault_shown[label] = self.fault_shown.get(label, 0.0) + one
            self.update(0, note=f"fault envelope: {label}, eta {point['eta']:.4g}", cost=one)

    def fault_done(self, env: dict) -> None:
        """An envelope is done: the rest of its expected cost (a bisection that ends at
        its bracket runs fewer runs), once its last configuration's rotor is."""
        label = env["label"]
        with self._lock:
            rest = self.fault_cost.get(label, {"total": 0.0})["total"] \
                - self.fault_shown.get(label, 0.0)
            if env["rotor"] == self.last_rotor and rest > 0:
                self.fault_shown[label] = self.fault_shown.get(label, 0.0) + rest
                self.update(0, note=f"fault envelope: {label} done", cost=rest)


def _side_process(workers: int | None = 1):
    """Spawned worker processes for the jobs that need nothing else of the study (the
    NMPC, the animation, the frontier figures; the fault envelope's configurations). Each
    ends as soon as this process does (:func:`studies.isolate.watch_parent`), so a
    ``kill -9`` of the study leaves none running."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from hycosim.studies.isolate import watch_parent

    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                               initializer=watch_parent, initargs=(os.getpid(),))
    # Started here, by this thread: a worker started on demand by a thread that ends
    # before the pool does (the fault envelope's bisection drivers) is killed with that
    # thread (watch_parent's PR_SET_PDEATHSIG), which broke the pool for later jobs.
    with contextlib.suppress(AttributeError, AssertionError):  # (CPython's own method)
        pool._launch_processes()  # type: ignore[attr-defined]
    return pool


def _halt(pool) -> None:
    """End a process pool now: its queued jobs cancelled, its workers killed (a job under
    way, a fault envelope's run of seconds, is dropped rather than waited for)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())  # (shutdown drops them)
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(OSError, AttributeError, ValueError):
            proc.kill()


@contextlib.contextmanager
def _halted_on_error(stop, *pools):
    """On any exception out of the block (a signal's ``KeyboardInterrupt`` first), the
    stop request is set and ``pools`` are halted before the ``with`` statements above wait
    for their jobs."""
    try:
        yield
    except BaseException:
        if stop is not None:
            stop.set()
        for pool in pools:
            _halt(pool)
        raise


class _Remembered:
    """The fault envelope's pool with a memory: each finished run (its survival point) is
    appended to ``path`` as one JSON line, keyed by what the run is (its loaded scenario,
    controller and seeds), and a run found there is answered from it at once, so a
    resumed study runs only the envelope's runs it had not finished (the bisections then
    take the same steps)."""

    def __init__(self, pool, path: Path):
        self.pool, self.path = pool, path
        self._lock = threading.Lock()
        self.known: dict[str, Any] = {}
        with contextlib.suppress(OSError):
            for line in path.read_bytes().splitlines(keepends=True):
                if not line.endswith(b"\n"):
                    break  # torn: the writer was killed
                with contextlib.suppress(ValueError, KeyError, TypeError):
                    rec = json.loads(line)
                    self.known[rec["key"]] = rec["point"]

    @staticmethod
    def key(sc, controller, seeds) -> str:
        import hashlib

        from hycosim.studies.scenario import run_identity

        text = json.dumps({"scenario": run_identity(sc), "controller": controller,
                           "seeds": list(seeds)}, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def submit(self, fn, sc, controller, seeds) -> Future:
        key = self.key(sc, controller, seeds)
        if key in self.known:
            done: Future = Future()
            done.set_result(self.known[key])
            return done
        fut = self.pool.submit(fn, sc, controller, seeds)
        fut.add_done_callback(lambda f: self._store(key, f))
        return fut

    def _store(self, key: str, fut: Future) -> None:
        if fut.cancelled() or fut.exception() is not None:
            return
        line = (json.dumps({"key": key, "point": fut.result()}) + "\n").encode()
        with self._lock, open(self.path, "ab") as fh:
            fh.write(line)
            fh.flush()
            os.fsync(fh.fileno())


def _frontier_figure(folder: Path, rows: list[dict], regime: str) -> Path:
    from .figures import frontier_figure, plt

    return frontier_figure(plt(), folder, rows, regime)


def _nominal(duration: float | None, sets: dict | None = None) -> Scenario:
    from hycosim.studies.scenario import load_scenario

    from .runs import base_overrides

    return load_scenario("paper-nominal", base_overrides(duration, sets))


def _animation(out: Path, sc: Scenario) -> Path:
    """The noisy run's animation (small and at 6 frames/s, so that it costs seconds)."""
    from hycosim.studies.animate import animate_run

    return animate_run(out / "runs" / "noise", out / "animation.gif", fps=6, speed=2.0, dpi=70,
                       scenario=sc).path


def _cpu(cpu0: float) -> str:
    """CPU seconds of this process and of its finished children (the pools): what the
    study costs however busy the machine is."""
    own = time.process_time() - cpu0
    try:
        import resource
    except ImportError:  # Windows: this process only
        return f"{own:.0f} s CPU here"
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return f"{own:.0f} s CPU here, {ru.ru_utime + ru.ru_stime:.0f} s in worker processes"


def _jsonable(obj):
    """Frontier points without their per-seed rows (those are in runs.csv); write_json
    makes the rest strict JSON."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items() if k != "by_seed"}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj


def _nmpc_run(sc: Scenario, steps: int = 150) -> dict:
    """The Gauss-Newton NMPC (gyroscopic terms, Armijo) in closed loop on the nonlinear
    attitude error model from 20 deg errors and a 1 rad/s yaw rate (the paper's Fig. 4)."""
    from hycosim.components.quadrotor.nmpc import GaussNewtonMPC
    from hycosim.components.quadrotor.plant import QuadrotorParams, torque_bounds

    c, m, dt = sc.controller, sc.controller["mpc"], sc.dt
    params = QuadrotorParams()
    tau = torque_bounds(params)
    du = np.array(c.du_max)
    Q = np.diag([m.q_angle] * 3 + [m.q_rate] * 3)
    gn = GaussNewtonMPC(params.inertia, dt, m.Np, m.Nc, Q, m.r_rate * np.eye(3),
                        -tau, tau, -du, du)
    x = np.array([np.radians(20), -np.radians(20), np.radians(20), 0.0, 0.0, 0.3])
    # The first (cold) solve with the paper's fixed step alpha = 0.2, for comparison.
    fixed = GaussNewtonMPC(params.inertia, dt, m.Np, m.Nc, Q, m.r_rate * np.eye(3),
                           -tau, tau, -du, du, alpha=0.2, max_iter=40)
    fixed.solve(x, np.zeros(3))
    u = np.zeros(3)
    hist, armijo, iters, us, xs = [], [], [], [], [x]
    for _ in range(steps):
        u = gn.solve(x, u)
        hist.append(list(gn.history))
        armijo.append(all(gn.armijo_ok))
        iters.append(gn.iterations)
        us.append(gn.time_us)
        x = gn.step(x, u)
        xs.append(x)
    return {"histories": hist, "armijo": armijo, "iterations": iters, "time_us": us,
            "states": np.array(xs), "dt": dt, "fixed_step_history": list(fixed.history)}



def _fault_note(runs: dict, env: dict) -> str:
    """What paper-fault's hybrid run did, and why (from the run and the box limit)."""
    sc, s = runs["fault"]["sc"], runs["fault"]["summary"]
    ft = sc.fault[0]
    box = env["limits"][ft.rotor]["box"]
    lost = "; ".join(f"agent {c['agent']} lost control at t = {c['lost_at_s']:.4g} s "
                     f"({c['reason']})" for c in s["control"] if not c["kept"])
    return (f"paper-fault keeps its honest outcome ({s['status']}): from t = "
            f"{ft.t_start:g} s rotor {ft.rotor} of agent {ft.agent} gives "
            f"{ft.eta:.0%} of its thrust, "
            f"{'below' if ft.eta < box else 'above'} the box limit eta = {box:.4f} "
            f"(Fig. 13): with the plain mixer, holding roll, pitch and yaw then needs more "
            f"yaw torque than the controllers' box, so no controller within it can (the "
            f"fault-aware allocation of the fault section can); "
            f"{lost or 'no agent lost control'}.")
