"""Simulating a scenario: the drivers of ``hycosim run``, the sweeps and the study.

:func:`simulate_scenario` (one run) and :func:`simulate_seeds` (many seeds as one
fleet) build the formation of a scenario, run it and summarise it
(:func:`studies.metrics.summarize`); :class:`StopOnSignals` makes SIGINT and
SIGTERM stop a run at a step boundary, :func:`simulate_interruptible` and
:func:`simulate_isolated` (in a child process) are the two ways ``hycosim run``
calls them. The FMU plant is chosen in :mod:`studies.fmu_plant`.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
from hycosim.automaton import Master, Trace
from hycosim.automaton.exceptions import ShapeError, SimulationError
from hycosim.components.quadrotor.plant import STATE_NAMES

from .metrics import summarize

if TYPE_CHECKING:
    from .model import ModelScenario
    from .scenario import Scenario

__all__ = ["AGENT_SIGNALS", "HANG_GRACE_S", "OPTIONAL_SIGNALS", "REFERENCE_SIGNAL",
           "SignalWatch", "StopOnSignals", "agent_trace", "exited_run", "hung_run",
           "isolated_child", "label_signals", "no_trace_summary",
           "simulate_interruptible", "simulate_isolated", "simulate_scenario",
           "simulate_tunings",
           "simulate_seeds"]


#: Seconds a run has, after SIGINT or SIGTERM, to stop at a step boundary before the
#: signal is taken as a hung call (an FMU's ``doStep`` that never returns) and the run is
#: ended from the watching thread (:class:`StopOnSignals`).
HANG_GRACE_S = 1.5


class SignalWatch:
    """SIGINT and SIGTERM to ``handle(signum, frame)`` in the main thread (a Python handler)
    and, outside the interpreter's loop, each signal's number to ``watch(signum)`` in a
    thread of its own: the C handler writes it to a pipe (:func:`signal.set_wakeup_fd`) that
    the thread reads, so a main thread stuck in a native call that never returns is still
    heard. Outside the main thread (where handlers cannot be set) it does nothing. The
    watching thread blocks the signals itself, so they still reach the main thread at once.
    """

    def __init__(self, handle: Callable, watch: Callable[[int], None], name: str):
        self._handle, self._watch_one, self._name = handle, watch, name
        self._old: dict = {}
        self._pipe: tuple[int, int] | None = None
        self._old_fd = -1

    @property
    def armed(self) -> bool:
        return self._pipe is not None

    def __enter__(self) -> SignalWatch:  # noqa: PYI034
        try:
            self._old = {s: signal.signal(s, self._handle) for s in (signal.SIGINT,
                                                                     signal.SIGTERM)}
        except ValueError:  # not the main thread: signals stay as they are
            self._old = {}
            return self
        r, w = os.pipe()
        os.set_blocking(w, False)  # the C handler must never block on it
        self._pipe = (r, w)
        self._old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        threading.Thread(target=self._watch, args=(r,), name=self._name, daemon=True).start()
        return self

    def _watch(self, r: int) -> None:
        """The watching thread: each signal byte on ``r`` (EOF when the block ends)."""
        with contextlib.suppress(AttributeError, ValueError, OSError):  # not for signals
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        while True:
            try:
                data = os.read(r, 64)
            except OSError:
                return
            if not data:
                os.close(r)
                return
            for signum in data:
                if signum in (signal.SIGINT, signal.SIGTERM):
                    self._watch_one(signum)

    def __exit__(self, *exc) -> None:
        if self._pipe is not None:
            signal.set_wakeup_fd(self._old_fd)
            os.close(self._pipe[1])  # the thread reads EOF and closes the read end
            self._pipe = None
        for s, h in self._old.items():
            signal.signal(s, h)


class StopOnSignals:
    """While active, SIGINT and SIGTERM ask the attached master to stop at the next step
    boundary (the run then saves what it has) instead of killing the process; before a
    master is attached (the diagram is being built) they abort with KeyboardInterrupt.

    A Python signal handler runs only when the main thread returns to the interpreter, so a
    native call that never returns (an FMU stuck in ``doStep``) would make the process deaf.
    The signal is therefore also taken outside the interpreter's loop: the C handler writes
    its number to a pipe (:func:`signal.set_wakeup_fd`) that a thread watches. When the run
    has not returned :data:`HANG_GRACE_S` after a signal, that thread calls ``on_hang(signum)``
    (which saves what the run has, :meth:`partial`, and ends the process with ``os._exit``),
    or without one ends the process with exit 128 + signum. A watching thread rather than a
    supervised child for every run: no second interpreter to start (about a second), no copy
    of the trace, and the partial trace is still there to save; ``--isolate`` remains for the
    FMUs that crash or exit.
    """

    #: The active instances, innermost last, for the C-level exit hook (:func:`_c_exit`).
    active: list[StopOnSignals] = []

    def __init__(self, grace: float = HANG_GRACE_S):
        self.signum: int | None = None
        self.master: Master | None = None
        self.grace = grace
        #: Called by the watching thread with the signal when the run did not return.
        self.on_hang: Callable[[int], None] | None = None
        #: Called when native code calls ``exit()`` during the run (an FMU): it saves what
        #: the run has and ends the process with a code of its own (else ``exit``'s stands).
        self.on_exit: Callable[[], None] | None = None
        self.exit_status: int | None = None  # the code native code passed to exit()
        #: Set by the simulation: the (trace, summary) of the run so far, or None.
        self.partial: Callable[[], tuple | None] | None = None
        self._signals = SignalWatch(self._handle, self._on_signal, "hycosim-signals")
        self._settled = threading.Event()
        self._lock = threading.Lock()
        self._taken = False  # the watching thread ends the run

    def __enter__(self) -> StopOnSignals:  # noqa: PYI034
        StopOnSignals.active.append(self)
        self._signals.__enter__()
        return self

    def _handle(self, signum, frame) -> None:
        first, self.signum = self.signum is None, signum
        if self.master is not None:
            self.master.request_stop()
        elif first:
            raise KeyboardInterrupt

    def _on_signal(self, signum: int) -> None:
        """The watching thread's part: stop the master, and end a run that has not returned
        within the grace."""
        if self._settled.is_set():
            return
        if self.signum is None:
            self.signum = signum
        master = self.master
        if master is not None:
            master.request_stop()
        if self._settled.wait(self.grace):
            return
        with self._lock:
            if self._settled.is_set():
                return
            self._taken = True
        self._end(signum)

    def _end(self, signum: int) -> None:
        """End a run that does not return: ``on_hang``, then the process."""
        try:
            if self.on_hang is not None:
                self.on_hang(signum)
        finally:
            with contextlib.suppress(Exception):
                sys.stderr.flush()
            os._exit(128 + signum)

    def settle(self) -> None:
        """From here the main thread ends the run: it has returned (or never calls native
        code: the parent of an isolated run). If the watching thread has already taken the
        end (the run came back too late), wait for it to end the process."""
        with self._lock:
            if not self._taken:
                self._settled.set()
                return
        threading.Event().wait()  # the watching thread ends the process

    def attach(self, master: Master | None) -> None:
        """Signals stop ``master`` at a step boundary; with None (after the run) they raise
        KeyboardInterrupt, once, and the run counts as returned (:meth:`settle`)."""
        self.master = master
        if master is None:
            self.settle()

    def arm_exit(self, on_exit: Callable[[], None]) -> None:
        """Call ``on_exit`` if native code calls ``exit()`` during the run (see
        :func:`_hook_c_exit`; a no-op where the hook is not allowed)."""
        _hook_c_exit()
        self.on_exit = on_exit

    def __exit__(self, *exc) -> None:
        with contextlib.suppress(ValueError):
            StopOnSignals.active.remove(self)
        if self._signals.armed:
            self.settle()
        self._signals.__exit__(*exc)


_C_EXIT_HOOK: list = []  # the ctypes callback registered with the C library's atexit
#: Whether a run may hook the C library's ``exit()``: only a process whose end
#: :func:`studies.cli.main` owns (its own command line), since the hook must not be
#: called after the interpreter is finalised (it would crash the process's normal exit).
C_EXIT_HOOK_ALLOWED = False


def c_exit_hooked() -> bool:
    """Whether :func:`_c_exit` is registered in this process."""
    return bool(_C_EXIT_HOOK)


def _c_exit(status: int = -1, arg=None) -> None:
    """Run by the C library's ``exit()`` (before the process ends): native code that calls
    it in a run (an FMU's ``exit(3)``) would otherwise end hycosim with a code the help
    gives to another cause, and nothing written. Python's own exit finds no active run."""
    stops = [s for s in StopOnSignals.active if s.on_exit is not None]
    if stops and not stops[-1]._settled.is_set():
        last = stops[-1]
        last.exit_status = None if status < 0 else status
        if last.on_exit is not None:
            last.on_exit()  # saves, then os._exit


def _hook_c_exit() -> None:
    """Register :func:`_c_exit` with the C library's exit (once): glibc's ``on_exit`` (which
    passes the status), else ``__cxa_atexit``; nowhere else (Windows, musl without them)."""
    if _C_EXIT_HOOK or sys.platform == "win32" or not C_EXIT_HOOK_ALLOWED:
        return
    import ctypes

    try:
        libc = ctypes.CDLL(None)
    except OSError:
        return
    if hasattr(libc, "on_exit"):
        hook = ctypes.CFUNCTYPE(None, ctypes.c_int, ctypes.c_void_p)(_c_exit)
        ok = libc.on_exit(hook, None) == 0
    elif hasattr(libc, "__cxa_atexit"):
        hook = ctypes.CFUNCTYPE(None, ctypes.c_void_p)(lambda arg: _c_exit())
        ok = libc.__cxa_atexit(hook, None, None) == 0
    else:
        return
    if ok:
        _C_EXIT_HOOK.append(hook)  # kept alive: the C library calls it at exit


def simulate_interruptible(sc: Scenario, controller, progress: bool, layout: str,
                           stop: StopOnSignals, rec: dict | None = None):
    """simulate_scenario with the signals stopping the master; a signal while the diagram
    is built gives no trace and an ``interrupted`` summary. ``rec``: the recording
    options (``record_every``, ``record_dtype``)."""
    try:
        # a state that overflows is reported by the plant or the master's output check
        # (one line, with block and time); numpy's warnings about it would come first
        with np.errstate(over="ignore", invalid="ignore"):
            return simulate_scenario(sc, controller, progress=progress, layout=layout,
                                     on_master=stop.attach, on_partial=_setter(stop),
                                     **(rec or {}))
    except KeyboardInterrupt:  # while the diagram was being built: nothing ran
        return None, no_trace_summary(sc, "interrupted"), {}
    finally:
        stop.settle()


def _setter(stop: StopOnSignals) -> Callable:
    def put(fn: Callable) -> None:
        stop.partial = fn
    return put


def no_trace_summary(sc: Scenario | ModelScenario, status: str, message: str | None = None
                     ) -> dict:
    """The summary of a run that left no trace (``status`` ``interrupted`` or ``failed``)."""
    return {"scenario": sc.name, "status": status, "t_reached": None,
            "error": None if message is None else {"message": message}, "control": [],
            "loss": {"vehicle": [], "formation": []}, "warnings": []}


def hung_run(stop: StopOnSignals, sc: Scenario | ModelScenario, signum: int) -> tuple:
    """The (trace, summary) of a run stuck in a call that did not return after ``signum``
    (from ``stop``'s watching thread): the trace to the last completed step (None if the
    run had not started) and an ``interrupted`` summary whose ``error`` names the block."""
    stop.signum = signum
    got = stop.partial() if stop.partial is not None else None
    trace, summary = got if got is not None else (None, no_trace_summary(sc, "interrupted"))
    end = (trace.meta.get("end") if trace is not None else None) or {}
    block = f"block {end['block']!r}" if end.get("block") else "a native call"
    summary["end"] = end or None
    summary["error"] = {"message": f"{block} did not return within {stop.grace:g} s of "
                                   f"{signal.Signals(signum).name}; the process was ended "
                                   f"without closing it", "block": end.get("block")}
    return trace, summary


def exited_run(stop: StopOnSignals, sc: Scenario | ModelScenario) -> tuple:
    """The (trace, summary) of a run in which native code called ``exit()``: the trace to
    the last completed step and a ``failed`` summary naming the block."""
    got = stop.partial() if stop.partial is not None else None
    trace, summary = got if got is not None else (None, no_trace_summary(sc, "failed"))
    end = (trace.meta.get("end") if trace is not None else None) or {}
    block = f"block {end['block']!r}" if end.get("block") else "native code"
    summary["status"], summary["end"] = "failed", None
    code = "exit()" if stop.exit_status is None else f"exit({stop.exit_status})"
    summary["error"] = {"message": f"{block} called {code} during its call, which would have "
                                   f"ended hycosim with that code", "block": end.get("block"),
                        "t": end.get("t"), "exit_status": stop.exit_status}
    return trace, summary


def isolated_child(sc: Scenario, controller, progress: bool, layout: str, rec: dict | None = None):
    """The child of ``hycosim run --isolate``: the run, its summary and the signal that
    stopped it (the info holds compiled kernels, which stay here). Stuck in a call after
    a signal, it sends what it has (:func:`hung_run`) from the watching thread."""
    from .isolate import answer

    with StopOnSignals() as stop:
        stop.on_hang = lambda signum: answer((*hung_run(stop, sc, signum), signum))
        trace, summary, _ = simulate_interruptible(sc, controller, progress, layout, stop, rec)
    return trace, summary, stop.signum


def simulate_isolated(sc: Scenario | ModelScenario, controller, layout: str, timeout: float | None,
                      progress: bool, stop: StopOnSignals, rec: dict | None = None, *,
                      child: tuple[Callable, tuple] | None = None):
    """:func:`simulate_interruptible` in a child process (:func:`studies.isolate.run_isolated`,
    wall-clock limit ``timeout``): a child that dies or is killed gives no trace and a
    ``failed`` or ``interrupted`` summary; the child's stopping signal is put in ``stop``.
    ``child``: another child function and its arguments, returning (trace, summary,
    signal) as :func:`isolated_child` does (a model's run: ``studies.model``)."""
    from .isolate import IsolatedRunDied, run_isolated

    plant = getattr(sc, "plant", None)
    fmu = f" (FMU {plant.fmu or 'hycosim quadrotor'})" \
        if plant is not None and plant.kind == "fmu" else ""
    fn, args = child or (isolated_child, (sc, controller, progress, layout, rec))
    stop.settle()  # this process only waits on the child: its main thread takes the signals
    try:
        trace, summary, signum = run_isolated(fn, *args, timeout=timeout,
                                              what=f"scenario {sc.name!r}")
    except IsolatedRunDied as exc:
        return None, no_trace_summary(sc, "failed", f"{exc}{fmu}"), {}
    except KeyboardInterrupt:
        stop.signum = stop.signum or signal.SIGINT
        return None, no_trace_summary(sc, "interrupted", f"the isolated run{fmu} did not send "
                                                  f"its trace within a few seconds of the signal"
                                                  f" and ended"), {}
    stop.signum = stop.signum or signum
    return trace, summary, {}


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
                      on_partial: Callable[[Callable], None] | None = None,
                      record_every: int | None = None, record_dtype: str | None = None,
                      stream_to=None, stream_above: int = 0):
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
    scenario's ``output.record_every`` and ``output.dtype``). ``on_partial`` is called
    with a function that gives, from another thread while the run is stuck in a block's
    call, the (trace, summary) recorded so far (status ``interrupted``; None before the
    run starts). ``stream_to`` (a path) streams the trace to that ``.npz`` as the run goes
    when it would exceed ``stream_above`` bytes (:class:`~automaton.master.Master`); the
    summary's ``recording`` says whether it did (``streamed``, ``chunk_samples``).
    Bad input (the diagram cannot be built) raises.
    """
    runs, info = _simulate(sc, controller, progress, layout, on_master, None, record_every,
                           record_dtype, on_partial, stream_to, stream_above)
    trace, summary = runs[0]
    return trace, summary, info


def simulate_seeds(sc: Scenario, seeds, controller: str | None = None,
                   progress: bool | None = None, *,
                   on_master: Callable[[Master], None] | None = None, traces: bool = True):
    """Run the formation of ``sc`` for every seed of ``seeds`` at once, as one fleet
    of independent copies (Monte Carlo in one run; see ``build(seeds=...)``).

    Returns a list of ``(trace, summary)``, one per seed, each as
    :func:`simulate_scenario` would give for ``sc`` with that seed (a test checks
    1e-9), and the info of the batch. ``wall_time_s`` of each summary is the
    batch's wall time over the number of seeds. A failure anywhere fails the batch:
    every summary is ``failed`` with the error (its ``agent`` names the copy's agent).
    ``traces=False`` gives ``(None, summary)`` pairs, the summaries computed over the
    whole fleet at once (what a sweep's rows need, at a fraction of the cost).
    """
    runs, info = _simulate(sc, controller, progress, "fleet", on_master, list(seeds),
                           traces=traces)
    return runs, info


def simulate_tunings(tunings, seeds, progress: bool | None = None, *,
                     on_master: Callable[[Master], None] | None = None, traces: bool = True):
    """Run many tunings of one architecture, each for every seed of ``seeds``, as one
    fleet of tuning groups (``build(tunings=...)``: the scenarios differ in their
    controller's tables only, :func:`studies.builder.tuning_key`).

    Returns a list of ``(trace, summary)``, tuning-major (tuning ``g``, seed ``seeds[r]``
    at ``g * len(seeds) + r``), each as :func:`simulate_scenario` would give for that
    tuning and seed (a test checks 1e-9), and the info of the batch. ``wall_time_s`` of
    each summary is the batch's wall time over its runs. A failure anywhere fails the
    batch, as :func:`simulate_seeds`'s; ``traces`` as :func:`simulate_seeds`'s.
    """
    tunings = list(tunings)
    runs, info = _simulate(tunings[0], None, progress, "fleet", on_master, list(seeds),
                           tunings=tunings, traces=traces)
    return runs, info


def _simulate(sc, controller, progress, layout, on_master, seeds, record_every=None,
              record_dtype=None, on_partial=None, stream_to=None, stream_above=0,
              tunings=None, traces=True):
    from .builder import build

    record_every = sc.output.record_every if record_every is None else record_every
    record_dtype = sc.output.dtype if record_dtype is None else record_dtype

    if controller is not None:  # (sets controller.kind: the one way to pick a controller)
        from .controllers import architecture

        sc = replace(sc, controller=replace(sc.controller, kind=architecture(controller).kind))
    plant_blocks = None
    if sc.plant.kind == "fmu":  # (imported here: a run of the Python plant needs none of it)
        from .fmu_plant import fmu_plant as plant_blocks
    diagram, info = build(sc, layout=layout, seeds=seeds, tunings=tunings,
                          plant_blocks=plant_blocks)
    record = info.record if traces else {k: v for k, v in info.record.items()
                                          if k in SUMMARY_SIGNALS}
    master = Master(diagram, sc.dt, record=record, progress=progress,
                    record_every=record_every, record_dtype=record_dtype,
                    stream_to=stream_to, stream_above=stream_above)
    if on_master is not None:
        on_master(master)
    wall = time.perf_counter()
    if on_partial is not None:
        def partial():
            tr = master.snapshot()
            return None if tr is None else \
                _results(sc, tr, info, layout, None, time.perf_counter() - wall, seeds)[0]
        on_partial(partial)
    error = None
    try:
        trace = master.run(sc.duration)
    except SimulationError as exc:
        trace, error = exc.trace, exc
    wall = time.perf_counter() - wall
    return _results(sc, trace, info, layout, error, wall, seeds, traces), info


#: The signals a summary reads (what a batch without traces records).
SUMMARY_SIGNALS = ("reference", "state", "attitude_ref", "torque_cmd")


def _results(sc, trace, info, layout, error, wall, seeds, traces: bool = True) -> list:
    """The (trace, summary) of each copy of a run from the master's ``trace``; without
    ``traces`` (a batch whose rows are all a sweep keeps) ``(None, summary)``, the
    summaries computed over the whole fleet at once (:func:`studies.metrics.
    summarize_batch`)."""
    topo, offsets, n = info.base
    seeds = info.seeds
    per_group = len(seeds) // max(len(info.tunings), 1)
    static = info.law and len(seeds) > 1 and _static_log(topo, trace)
    copies = []
    for r, seed in enumerate(seeds):
        rows = slice(r * n, (r + 1) * n)
        sc_r = sc if len(seeds) == 1 else replace(sc, seed=seed)
        info_r = info if len(seeds) == 1 else replace(info, topology=topo, offsets=offsets,
                                                      rows=rows, law=static)
        if info.tunings:  # its tuning group's scenario and tube
            g = r // per_group
            sc_r = replace(info.tunings[g], seed=seed)
            info_r = replace(info_r, tube=info.tubes[g])
        copies.append((rows, sc_r, info_r))
    if not traces and layout == "fleet":
        from .metrics import summarize_batch

        summaries = summarize_batch([c[1] for c in copies], trace, [c[2] for c in copies],
                                    info, wall / len(seeds))
        pairs: list[tuple[Any, dict]] = [(None, s) for s in summaries]
    else:
        pairs = []
        for rows, sc_r, info_r in copies:
            tr = agent_trace(trace, layout, n, rows, len(seeds) > 1)
            label_signals(tr, n)
            pairs.append((tr, summarize(sc_r, tr, info_r, wall / len(seeds))))  # type: ignore[arg-type]
    out = []
    for tr, summary in pairs:  # type: ignore[assignment]
        stream = trace.meta.get("stream")
        summary["recording"].update(streamed=stream is not None,
                                    chunk_samples=None if stream is None else
                                    stream["chunk_samples"])
        summary["end"] = trace.meta.get("end")
        if error is not None:
            summary["status"], summary["error"] = "failed", _error_report(error, layout, n)
        elif trace.meta.get("stopped"):
            summary["status"] = "interrupted"
        elif summary["end"] and summary["end"]["reason"] not in ("completed", "stop requested"):
            summary["status"] = "terminated"  # a block (an FMU) asked to end the run early
        out.append((tr, summary))
    return out


def agent_trace(trace: Trace, layout: str, n: int, rows: slice, copy: bool) -> Trace:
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
        # the run's own (K, N) modes: not sliced, so that a streamed trace's stay in its file
        mode = None if mode is None else mode[:, rows] if copy else mode
    else:
        for name in names:
            if name != "mode":
                tr.signals[name] = np.stack([trace.signals.pop(f"agent{i}.{name}")
                                             for i in range(n)], axis=1)
        # a switch for one agent is a family of one: (K, 1)
        modes = [m for i in range(n) if (m := trace.modes.get(f"ctrl{i}")) is not None]
        mode = None if len(modes) < n else \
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
