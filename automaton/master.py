"""The co-simulation master: fixed macro step, multirate blocks.

One macro step from ``t_k = t0 + k*h`` (computed, never accumulated):

1. **output pass** - every block due at ``t_k`` computes its outputs.
   *Gauss-Seidel* (default): in the diagram's evaluation order, each
   feedthrough block first reads the fresh outputs of its sources, so
   feedthrough chains see values at ``t_k``. *Jacobi*: all blocks compute in
   parallel from the values exchanged at the previous communication point
   (feedthrough chains get a one-step delay; algebraic loops are allowed).
   *Iterate*: as Gauss-Seidel, and each algebraic loop (a strongly connected set of
   feedthrough blocks) is solved at ``t_k`` by iteration to ``loop_tol``
   (:mod:`automaton.loops`: fixed point with relaxation, then Newton), its blocks
   re-evaluated at the same time with new inputs (an FMU's inputs set and outputs read
   again, as FMI allows between steps; our own stateful blocks, a hybrid automaton or a
   controller whose output changes its state, rolled back before each evaluation);
   iterations and residual go to ``trace.meta["loops"]``.
2. the recorded signals are stored for ``t_k``;
3. **step pass** - every block due at ``t_k`` reads its inputs at ``t_k`` and
   advances by its own period (``h`` or an integer multiple of it).

Initialisation (``initialization='connected'``, the default, as FMI defines it): every
FMU (a block of the :class:`~automaton.protocols.Initializable` protocol) enters
initialisation mode with its start values and parameters set; then the blocks its inputs
depend on are evaluated at ``t0`` in dependency order (an FMU's outputs by its initial
unknowns), each connected input set from its source's value, and loops among them are
iterated to ``loop_tol`` as above; then every FMU exits initialisation together.
``trace.meta["initialization"]`` says how it converged; a loop that does not converge
stops the run with one line naming it. ``initialization='start'``: each block
initialises alone and FMUs leave initialisation with their inputs at their start values.

When the run ends, normally or by an error, every block's ``close()`` is
called (FMU instances are freed); ``initialize()`` starts a block afresh.

After the last step the output pass runs once more, so a trace of
``K`` steps holds ``K + 1`` samples, ``t_0 .. t_K``.

Checks that stay on: after each block's output pass, every output must have
its declared shape and be finite; otherwise the run fails with a
:class:`SimulationError` naming the block, the port and the time (the cost is
measured by ``studies/benchmarks/output_check.py``). ``t_stop`` must lie on
the step grid (a shorter last step would break every discrete block designed
for ``h``), and a trace that would not fit in :data:`MAX_TRACE_BYTES` is
refused before anything is allocated.

Streaming: with ``stream_to`` a path, a run whose trace would exceed ``stream_above``
bytes records into a buffer of ``stream_chunk`` samples and appends each full buffer to
that ``.npz`` (:mod:`automaton.trace_stream`), so its memory does not grow with its
duration; the trace it returns reads its signals from the file, and
``trace.meta["stream"]`` says where and in which chunks. Such a trace is limited by the
free disk space, not by :data:`MAX_TRACE_BYTES`.

Stopping early: :meth:`Master.request_stop` (safe to call from a signal
handler or another thread) makes the run end at the next step boundary; the
trace then ends at the last completed step and ``trace.meta["stopped"]`` is
True.
"""

from __future__ import annotations

import math
import sys
import time
import types
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from .block import Block, port_shape
from .diagram import Diagram
from .events import bracket_root
from .exceptions import (
    ParameterError,
    SimulationError,
    SimulationTerminated,
    WiringError,
    did_you_mean,
)
from .loops import AlgebraicLoop, LoopStats, is_loop, schedule
from .native import Library, Signature, choose, register
from .progress import Progress
from .protocols import Eventful, Initializable, Located, Modal
from .superdense import Superdense
from .trace import Trace
from .trace_stream import NpzStore
from .validate import positive_float, positive_int

__all__ = ["MAX_TRACE_BYTES", "Master", "register_loop", "simulate"]

_SCHEMES = ("gauss-seidel", "jacobi", "iterate")
_INITIALIZATIONS = ("connected", "start")

#: The largest trace (recorded samples x 8 bytes) a run may allocate: 2 GiB, so a typo in
#: ``t_stop`` or the step fails at once with the estimate instead of exhausting memory.
MAX_TRACE_BYTES = 2 * 2**30
#: A streamed run's buffer: about this many bytes of samples.
_CHUNK_BYTES = 8 * 2**20
#: The macro steps of a compiled loop's first call (:func:`register_loop`); a call that
#: took less than half of :data:`_FAST_CALL_S` doubles the next, so a stop request or the
#: progress bar waits about that long at most, and cheap steps pay for few calls.
_FAST_STEPS = 1024
_FAST_CALL_S = 0.02
#: Factories of compiled whole-run loops, tried in turn by each run (:func:`register_loop`).
_LOOPS: list[Any] = []


def register_loop(factory) -> None:
    """Let ``factory(run)`` take over the macro steps of runs it can serve.

    ``factory`` is called with each run (a ``_Run``, after its initialisation) and
    returns None to leave it to the master's own loop, or an object whose
    ``advance(run, k0, k1, step_first, row)`` runs, in one native call, the step pass of
    step ``k0 - 1`` when ``step_first``, then for ``k = k0 .. k1`` the output pass, the
    output check and the record of step ``k`` (into ``run.rec``'s arrays from row
    ``row`` on, every ``record_every``-th step and the last) and, but for ``k1``, its
    step pass, exactly as the master's loop would (the same calls, the same trace); it
    returns the samples it recorded. On a failure it sets ``run.k``, ``run.t``,
    ``run.n_rec``, ``run.before`` and ``run.passes.current`` where the master's loop
    would have them and raises what that loop would raise. The FMU blocks register
    theirs (``components.fmi.loop``); ``run.loop`` names the loop that ran.
    """
    if factory not in _LOOPS:
        _LOOPS.append(factory)


def _chunk_end(k0: int, room: int, every: int, n_steps: int, most: int) -> int:
    """The last step ``k1`` of a compiled call from ``k0``: at most ``most`` steps and
    at most ``room`` recorded samples in ``k0 .. k1`` (every ``every``-th step and the
    last are recorded), ``n_steps`` at the latest."""
    k1 = min(n_steps, k0 + most - 1)
    first = -(-k0 // every) * every  # the first recorded multiple of every >= k0
    k1 = min(k1, first + room * every - 1)  # the (room + 1)-th multiple is not reached
    if k1 == n_steps and n_steps % every:  # the last step is recorded too
        multiples = (n_steps - first) // every + 1 if first <= n_steps else 0
        if multiples + 1 > room:
            k1 = n_steps - 1
    return max(k0, k1)


def _check_disk(path: Path, need: int) -> None:
    """A streamed trace of ``need`` bytes must fit on the disk of ``path``."""
    import shutil

    folder = Path(path).resolve().parent
    if not folder.is_dir():
        raise ParameterError(f"`stream_to` {str(path)!r}: its folder does not exist.")
    free = shutil.disk_usage(folder).free
    if need > free:
        raise ParameterError(f"`stream_to` {str(path)!r}: the trace needs {need / 2**30:.3g} "
                             f"GiB and its disk has {free / 2**30:.3g} GiB free.")


class Master:
    """Drive a :class:`Diagram` with a fixed macro step.

    Parameters
    ----------
    diagram : Diagram
    step : float
        The macro (base) step ``h`` > 0. Every block period must be an
        integer multiple of it.
    t0 : float
        Start time.
    scheme : {'gauss-seidel', 'jacobi', 'iterate'}
        How feedthrough blocks exchange values within a step: in evaluation order with
        algebraic loops refused, in parallel with a one-step delay, or in evaluation
        order with each algebraic loop solved by iteration.
    record : iterable of 'block.port', or mapping alias -> 'block.port', optional
        Signals to record; default every output of every block. For a block that
        offers it (an FMU: ``variable_size`` / ``variables_reader``) the part after the
        dot may be any numeric variable that is not an output (a local, a parameter, a
        calculated parameter, by its FMI name: ``"body.der(v)"``), read together once
        per recorded sample, after the output pass (before that point's inputs reach a
        block without feedthrough).
    progress : bool, optional
        Show a progress bar on stderr; default: when stderr is a terminal and
        the run has 10 000 steps or more.
    record_every : int
        Record every ``record_every``-th step (and the last): a trace that long
        runs can afford (its times are ``trace.t``; ``trace.meta`` says so).
    record_dtype : {'float64', 'float32'}
        The recorded signals' type: float32 halves the trace (modes stay ints).
    event_location : bool
        Locate the guard crossings of located hybrid automata inside the macro
        step, also for guards on signals of other blocks: after each step the
        guards are evaluated on fresh outputs; on a crossing every block is
        rolled back, the step is redone to the event (root found by Illinois on
        the step length; the edge is taken on the bracket's right side, where the
        guard holds), and the rest of the step is
        integrated from the event. Needs Gauss-Seidel and every block either
        ``stateless`` or rollback-capable. Discrete blocks (with a period) make
        their update once, at the start of the macro step; between events only
        blocks without a period are advanced. Blocks with events of their own (FMI 3
        co-simulation FMUs in Event Mode, :class:`~automaton.protocols.Eventful`) end
        the macro step of the whole diagram at their events and go through FMI's event
        iteration there with the blocks their outputs reach
        (:mod:`automaton.superdense`); the values before and after each such instant
        are in ``trace.events``.
    event_tol : float
        Width of the located event's bracket, seconds.
    check_outputs : bool
        Check the shape and finiteness of every output after each output pass
        (default; switch off only to measure what the check costs).
    initialization : {'connected', 'start'}
        Initialise the FMUs together with their connected inputs set from their
        sources at ``t0`` (FMI's initialisation), or each alone at its start values.
    loop_tol : float
        Tolerance of the algebraic loops solved by iteration (initialisation and the
        'iterate' scheme): ``max|Phi(U) - U| <= loop_tol * (1 + max|U|)``.
    loop_max_iter : int
        Iterations of each method (fixed point, then Newton) per solve.
    loop_relax : float
        Relaxation of the fixed-point iteration, in (0, 1].
    stream_to : str or Path, optional
        Stream the trace to this ``.npz`` as the run goes (see the module docstring):
        the file is written in chunks, complete when :meth:`run` returns, and the
        returned trace's signals are read from it (:class:`~automaton.trace_stream.
        StoredArray`). Numeric signals only.
    stream_above : int
        Stream only when the trace would exceed this many bytes (default 0: always,
        when ``stream_to`` is given); below it the trace stays in memory and nothing
        is written.
    stream_chunk : int, optional
        Samples per chunk; default about 8 MB of samples.
    native : bool
        Run the macro steps after the first as native calls where blocks have compiled
        kernels (:mod:`automaton.chain`, D33): their calls in evaluation order with the
        wiring and the recording in one C call, Python only for blocks without kernels
        and at events; the same trace as the Python steps (to 1e-9). Off, or where it
        does not apply (no compiler, ``HYCOSIM_KERNEL=numpy``, another scheme, loops,
        event location, a thinned or float32 trace), every step is Python's; a streamed
        trace is recorded natively into its buffers, written out between two steps.
    """

    def __init__(self, diagram: Diagram, step: float, *, t0: float = 0.0,
                 scheme: str = "gauss-seidel",
                 record: Iterable[str] | Mapping[str, str] | None = None,
                 progress: bool | None = None, event_location: bool = False,
                 event_tol: float = 1e-12, check_outputs: bool = True, record_every: int = 1,
                 record_dtype: str = "float64", initialization: str = "connected",
                 loop_tol: float = 1e-10, loop_max_iter: int = 50, loop_relax: float = 1.0,
                 stream_to: str | Path | None = None, stream_above: int = 0,
                 stream_chunk: int | None = None, native: bool = True):
        if not isinstance(diagram, Diagram):
            raise ParameterError(f"`diagram` must be a Diagram; got {type(diagram).__name__}.")
        self.diagram = diagram
        self.step = positive_float("step", step)
        self.t0 = float(t0)
        if scheme not in _SCHEMES:
            raise ParameterError(f"`scheme` must be one of {_SCHEMES}; got {scheme!r}"
                                 f"{did_you_mean(str(scheme), _SCHEMES)}.")
        self.scheme = scheme
        if initialization not in _INITIALIZATIONS:
            raise ParameterError(f"`initialization` must be one of {_INITIALIZATIONS}; got "
                                 f"{initialization!r}"
                                 f"{did_you_mean(str(initialization), _INITIALIZATIONS)}.")
        self.initialization = initialization
        self.loop_tol = positive_float("loop_tol", loop_tol)
        self.loop_max_iter = positive_int("loop_max_iter", loop_max_iter)
        self.loop_relax = float(loop_relax)
        if not 0.0 < self.loop_relax <= 1.0:
            raise ParameterError(f"`loop_relax` must be in (0, 1]; got {loop_relax!r}.")
        self.order = diagram.build(allow_loops=(scheme != "gauss-seidel"))
        #: the evaluation order as groups: one block, or an algebraic loop ('iterate')
        self.groups: list[tuple[str, ...]] = [(n,) for n in self.order]
        if scheme == "iterate":
            self.groups = schedule(diagram.blocks, diagram.connections, self.order,
                                   lambda b: b.feedthrough)
            self.order = [n for g in self.groups for n in g]
            for g in self.groups:
                for n in g if self._is_loop(g) else ():
                    b = diagram.blocks[n]
                    if isinstance(b, Modal) and not b.supports_rollback:
                        raise ParameterError(f"block {n!r} is in the algebraic loop "
                                             f"{' -> '.join(g)} and changes its mode when "
                                             f"evaluated, but cannot roll back "
                                             f"(get_state/set_state).")
        self.progress = progress
        self.native = bool(native)
        self.check_outputs = bool(check_outputs)
        self.record_every = positive_int("record_every", record_every)
        if record_dtype not in ("float64", "float32"):
            raise ParameterError(f"`record_dtype` must be 'float64' or 'float32'; got "
                                 f"{record_dtype!r}.")
        self.record_dtype = record_dtype
        if stream_to is not None and not isinstance(stream_to, (str, Path)) or \
                isinstance(stream_to, str) and not stream_to.strip():
            raise ParameterError(f"`stream_to` must be a path (str or Path) or None; got "
                                 f"{stream_to!r}.")
        self.stream_to = None if stream_to is None else Path(stream_to)
        if isinstance(stream_above, bool) or not isinstance(stream_above, (int, np.integer)) \
                or stream_above < 0:
            raise ParameterError(f"`stream_above` must be a non-negative int (bytes); got "
                                 f"{stream_above!r}.")
        self.stream_above = int(stream_above)
        self.stream_chunk = None if stream_chunk is None else \
            positive_int("stream_chunk", stream_chunk)
        self._stop_requested = False
        self._run: _Run | None = None  # the run in progress, for :meth:`snapshot`
        #: the macro steps the last run made natively (:mod:`automaton.chain`; 0: none)
        self.native_steps = 0
        blocks = diagram.blocks
        self._ratio = {n: self._period_ratio(b) for n, b in blocks.items()}
        if record is None:
            record = {f"{n}.{p}": f"{n}.{p}" for n in self.order for p in blocks[n].outputs}
        elif not isinstance(record, Mapping):
            record = {r: r for r in record}
        self._record: list[tuple[str, Any, str, tuple[int, ...]]] = []
        #: blocks whose variables other than outputs are recorded (an FMU's locals and
        #: parameters): read together once per recorded sample
        self._watches: dict[str, _Watch] = {}
        for alias, ref in record.items():
            name, port = diagram._split(ref, "record")
            b = blocks[name]
            if port in b.outputs:
                self._record.append((alias, b.y, port, port_shape(b.outputs[port])))
                continue
            size_of = getattr(b, "variable_size", None)
            if size_of is None:
                raise WiringError(f"`record`: block {name!r} has no output {port!r}"
                                  f"{did_you_mean(port, b.outputs)}.")
            w = self._watches.setdefault(name, _Watch(b))
            w.names.append(port)
            self._record.append((alias, w, port, (int(size_of(port)),)))
        # components a block names (``port_labels``) become the trace's labels
        self._labels = {alias: [f"{n}.{c}" for c in labels] for alias, ref in record.items()
                        for n, port in [diagram._split(ref, "record")]
                        if port in blocks[n].outputs
                        and (labels := getattr(blocks[n], "port_labels", {}).get(port))
                        and len(labels) == int(np.prod(port_shape(blocks[n].outputs[port])))}
        # hybrid automata and families: they record a mode per sample
        self._automata: list[Modal] = [b for b in (blocks[n] for n in self.order)
                                       if isinstance(b, Modal)]
        self.event_location = bool(event_location)
        self.event_tol = positive_float("event_tol", event_tol)
        self._located: list[Located] = []
        if self.event_location:
            if scheme != "gauss-seidel":
                raise ParameterError("`event_location` needs scheme='gauss-seidel'.")
            bad = [n for n in self.order if not (blocks[n].stateless
                                                 or blocks[n].supports_rollback)]
            if bad:
                raise ParameterError(f"`event_location` rolls every block back, but "
                                     f"{', '.join(map(repr, bad))} can neither roll back "
                                     f"(get_state/set_state) nor is stateless.")
            self._located = [a for a in self._automata
                             if isinstance(a, Located) and a.semantics == "located"]
        #: blocks with events of their own in their event mode (FMI 3 co-simulation FMUs):
        #: with event location the master ends the macro step at their events
        self._eventful: list[Any] = [blocks[n] for n in self.order
                                     if getattr(blocks[n], "event_mode", False)
                                     and isinstance(blocks[n], Eventful)]
        timed = [b.name for b in self._eventful if b.period is not None]
        if self.event_location and timed:
            raise ParameterError(f"`event_location` ends the macro step at the events of "
                                 f"{', '.join(map(repr, timed))}, which run in Event Mode with "
                                 f"a period; give them none (their events set their own "
                                 f"communication points).")
        self._hybrid = Superdense(self, self._eventful) \
            if self.event_location and self._eventful else None

    def _is_loop(self, group: tuple[str, ...]) -> bool:
        d = self.diagram
        return is_loop(group, d.blocks, d.connections, lambda b: b.feedthrough)

    def _period_ratio(self, b: Block) -> int:
        # A block made for one sample time (a discrete controller design, duck-typed by its
        # ``design_period``) is refused at any other: it would act at the wrong instants.
        design = getattr(b, "design_period", None)
        if design is not None:
            every = self.step if b.period is None else b.period
            if abs(every - design) > 1e-9 * design:
                raise ParameterError(f"block {b.name!r} would run every {every!r} s, but its "
                                     f"design was made for the sample time dt = {design!r} s; "
                                     f"give it period={design!r} or design it for {every!r} s.")
        if b.period is None:
            return 1
        r = b.period / self.step
        n = int(round(r))
        if n < 1 or abs(r - n) > 1e-9 * max(1.0, r):
            raise ParameterError(f"block {b.name!r}: `period` must be an integer multiple of the "
                                 f"master step {self.step!r}; got {b.period!r}.")
        return n

    def request_stop(self) -> None:
        """Make the current (or next) :meth:`run` end at the next step boundary.

        Only sets a flag, so it is safe in a signal handler; the run returns
        the trace up to the last completed step with ``meta["stopped"] = True``. A run
        whose steps a compiled loop makes (:func:`register_loop`) sees the flag when
        its current call ends (calls last about 20 ms at most).
        """
        self._stop_requested = True

    def snapshot(self) -> Trace | None:
        """The trace recorded so far by the run in progress (None outside a run), without
        ending it or touching its blocks.

        For another thread, when a block's call never returns (a hung FMU ``doStep``): the
        samples of the completed steps, ``meta["stopped"] = True`` and ``meta["end"]``
        ``{"reason": "no return", "t": ..., "block": ...}`` naming the block being called.
        """
        run = self._run
        if run is None:
            return None
        n = run.samples()  # counted after a sample is whole, so these rows are complete
        trace = run._stored(n, flush=False) if run.store is not None else \
            run.trace.truncated(n)
        for a, _, _ in run.autos:
            trace.jumps.extend(list(a.jumps))
        if self._hybrid is not None:
            trace.events.extend(e for e in list(self._hybrid.events)
                                if n and e.t <= trace.t[-1])
        trace.jumps.sort(key=lambda j: (j.t, j.block, -1 if j.instance is None else j.instance,
                                        j.j))
        t = float(trace.t[-1]) if n else self.t0
        block = run.current or _calling()
        trace = run._meta(trace, t, True, {"reason": "no return", "t": t,
                                           "block": None if block is None else block.name})
        return run._sealed(trace) if run.store is not None else trace

    def run(self, t_stop: float) -> Trace:
        """Simulate from ``t0`` to ``t_stop`` and return the trace.

        A block may end the run early by raising
        :class:`~automaton.exceptions.SimulationTerminated` (an FMU that asks to
        stop): the trace returned then ends with a sample at that time (the
        stopping block's outputs there, the others' held from the last
        communication point), and ``trace.meta["end"]`` holds ``reason``, ``t``,
        ``block`` and ``message`` (``{"reason": "completed", "t": t_stop}`` for a
        run that reached ``t_stop``, ``"stop requested"`` after :meth:`request_stop`).

        Raises
        ------
        ParameterError
            If ``t_stop`` is not on the step grid ``t0 + k*step`` (k >= 1), or the
            trace would exceed :data:`MAX_TRACE_BYTES`.
        SimulationError
            When a block fails or sets an output of the wrong shape or a
            non-finite value; it carries ``t``, ``block`` and the partial ``trace``.
        """
        n_steps = self._steps_to(t_stop)
        run = self._run = _Run(self, n_steps)
        # The master's marks on the blocks live for this run only: a Master built and never
        # run, or one that ran before, leaves the blocks as it found them.
        for a in self._located:
            a.master_locates = True
        if self._hybrid is not None:
            self._hybrid.reset(run.plan)
            for b in self._eventful:
                b.master_events = True
        try:
            run.initialize()
            run.steps()
        except SimulationTerminated as stop:
            # A block asked to end the run (e.g. an FMU's terminateSimulation): a clean
            # end, with the samples recorded so far and the reason in the end status.
            return run.ended(stop)
        except SimulationError as exc:
            exc.trace = run.partial()
            exc.t = run.t if exc.t is None else exc.t
            if exc.block is None and run.current is not None:
                exc.block = run.current.name
            raise
        except Exception as exc:
            where = f"block {run.current.name!r}" if run.current is not None else "the master"
            raise SimulationError(f"step {run.k} (t = {run.t:.6g} s) failed in {where}: "
                                  f"{type(exc).__name__}: {exc}", t=run.t,
                                  block=None if run.current is None else run.current.name,
                                  trace=run.partial()) from exc
        else:
            return run.completed()
        finally:
            for a in self._located:
                a.master_locates = False
            for b in self._eventful:
                b.master_events = False
            run.close()
            self._run = None

    def _recorded_steps(self, n_steps: int) -> np.ndarray:
        """The steps whose samples are recorded: every ``record_every``-th and the last."""
        steps = np.arange(0, n_steps + 1, self.record_every)
        return steps if steps[-1] == n_steps else np.append(steps, n_steps)

    def _steps_to(self, t_stop: float) -> int:
        """The number of steps to ``t_stop``, which must be on the grid and fit in memory
        (or, streamed, on the disk)."""
        n_steps = self._grid_steps(t_stop)
        samples, width, need = self._trace_size(n_steps)
        if self._streams(need):
            _check_disk(self.stream_to, need)  # type: ignore[arg-type]
        elif need > MAX_TRACE_BYTES:
            raise ParameterError(f"`t_stop` = {float(t_stop):g} means {samples:.3g} samples "
                                 f"of {width} recorded values, a trace of "
                                 f"{need / 2**30:.3g} GiB; the limit is "
                                 f"{MAX_TRACE_BYTES / 2**30:.3g} GiB (MAX_TRACE_BYTES; "
                                 f"stream_to= streams it to disk instead).")
        return n_steps

    def _grid_steps(self, t_stop: float) -> int:
        """The number of steps to ``t_stop``, which must be on the grid."""
        t_stop = float(t_stop)
        if not np.isfinite(t_stop) or t_stop <= self.t0:
            raise ParameterError(f"`t_stop` must be a finite time after t0 = {self.t0!r}; "
                                 f"got {t_stop!r}.")
        span = (t_stop - self.t0) / self.step
        n_steps = round(span)
        if n_steps < 1:
            raise ParameterError(f"`t_stop` - t0 must cover at least one step of {self.step!r}; "
                                 f"got {t_stop - self.t0!r}.")
        if abs(span - n_steps) > 1e-9 * max(1.0, span):
            lo, hi = (self.t0 + k * self.step for k in (int(np.floor(span)), int(np.ceil(span))))
            raise ParameterError(f"`t_stop` must be on the step grid t0 + k*{self.step!r}; got "
                                 f"{t_stop!r} (the nearest grid times are {lo:.12g} and "
                                 f"{hi:.12g}).")
        return n_steps

    def _trace_size(self, n_steps: int) -> tuple[int, int, int]:
        """Samples, values per sample and bytes of the trace of ``n_steps`` steps."""
        width = sum(math.prod(shape) for *_, shape in self._record) + \
            2 * sum(math.prod(np.shape(a.mode_index)) for a in self._automata)
        samples = recorded_samples(n_steps, self.record_every)
        return samples, width, np.dtype(self.record_dtype).itemsize * samples * width

    def _streams(self, nbytes: int) -> bool:
        return self.stream_to is not None and nbytes > self.stream_above

    def trace_nbytes(self, t_stop: float) -> int:
        """The bytes of the trace a run to ``t_stop`` records (its signals at the
        recording's float type, the automata's modes and jump counters at 8 bytes)."""
        return self._trace_size(self._grid_steps(t_stop))[2]

    # -- event location across blocks -------------------------------------------------------
    def _advance(self, plan, k: int, t: float, dt: float, first: bool) -> None:
        """Step every block from ``t`` by ``dt``; discrete blocks only in the first piece."""
        h = self.step
        for b, n, ws, _ in plan:
            if b.period is not None:
                if not first or k % n:
                    continue
                dtb = n * h
            elif dt <= 0.0:
                continue
            else:
                dtb = dt
            for u, ip, y, op in ws:
                u[ip] = y[op]
            b.do_step(t, dtb)

    @staticmethod
    def _probe(plan, t: float) -> None:
        """Outputs at ``t`` of the blocks without a period (discrete ones hold theirs)."""
        for b, _, ws, ft in plan:
            if b.period is None:
                if ft:
                    for u, ip, y, op in ws:
                        u[ip] = y[op]
                b.output(t)

    def _step_with_events(self, plan, k: int, t: float, h: float) -> None:
        t_end, tc, first = t + h, t, True
        while True:
            snap = [(b, b.get_state()) for b, *_ in plan if not b.stateless]
            before = [(a, a.jump_count, a.armed_phis(tc)) for a in self._located]
            self._advance(plan, k, tc, t_end - tc, first)
            self._probe(plan, t_end)
            cands = [(a, i, p0) for a, jc, lst in before if a.jump_count == jc
                     for i, p0 in lst if p0 <= 0.0 and a.phi(i, t_end) > 0.0]
            if not cands:
                return

            # bound now: bracket_root calls g within this pass only
            def g(tau: float, snap=snap, tc=tc, first=first, cands=cands) -> float:
                for b, s in snap:
                    b.set_state(s)
                self._advance(plan, k, tc, tau, first)
                self._probe(plan, tc + tau)
                return max(a.phi(i, tc + tau) for a, i, _ in cands)

            g_end = max(a.phi(i, t_end) for a, i, _ in cands)
            g_0 = max(p0 for *_, p0 in cands)
            _, tau = bracket_root(g, 0.0, t_end - tc, g_0, g_end,
                                  self.event_tol * max(1.0, abs(t_end)))
            # The event's right side (the guard holds there): a block that advances in
            # whole internal steps jumps across the threshold, and firing on the left
            # side would leave the state inside the reverse guard (Zeno).
            g(tau)
            te = tc + tau
            a, i, _ = max(cands, key=lambda c: c[0].phi(c[1], te))
            a.fire(i, te)
            self._probe(plan, te)
            tc, first = te, False

    @staticmethod
    def _close(blocks: list[Block]) -> None:
        """Release what blocks hold (FMU instances); a failing close does not mask the run."""
        for b in blocks:
            try:
                b.close()
            except Exception:  # noqa: BLE001
                pass

    @staticmethod
    def _finish(trace: Trace, autos) -> None:
        for a, _, _ in autos:
            trace.jumps.extend(a.jumps)
        trace.jumps.sort(key=lambda j: (j.t, j.block, -1 if j.instance is None else j.instance,
                                        j.j))


def _calling() -> Block | None:
    """The block a pass (of any thread) is calling: the passes keep it in a local (their
    hot loop), which the thread's frame shows while the call has not returned."""
    codes = (_Passes.output.__code__, _Passes.step.__code__)
    for frame in sys._current_frames().values():
        f: types.FrameType | None = frame
        while f is not None:
            if f.f_code in codes:
                b = f.f_locals.get("current")
                return b if isinstance(b, Block) else None
            f = f.f_back
    return None


class _Passes:
    """A diagram's macro step as two passes, its plan resolved once: :meth:`output` (every
    block due at step ``k`` computes its outputs at ``t``, then the output check) and
    :meth:`step` (every block due advances by its period). :class:`_Run` calls them for a
    :class:`Master`, :class:`~automaton.subsystem.Subsystem` for its inner diagram.

    On an exception, :attr:`current` names the block that was being called.
    """

    def __init__(self, master: Master):
        d = master.diagram
        self.master = master
        self.blocks = blocks = [d.blocks[n] for n in master.order]
        for (bn, port), val in d.fixed_inputs.items():
            d.blocks[bn].u[port] = val
        # Pre-resolved wires: (input dict, input name, source output dict, source port);
        # with the blocks at both ends in ``self.full`` (the loops' tear variables).
        wires: dict[str, list[tuple]] = {n: [] for n in master.order}
        self.full: dict[str, list[tuple]] = {n: [] for n in master.order}
        for c in d.connections:
            y = d.blocks[c.src].y
            w = (d.blocks[c.dst].u, c.dst_port,
                 y if c.transform is None else _Transformed(y, c.transform), c.src_port)
            wires[c.dst].append(w)
            self.full[c.dst].append((d.blocks[c.dst], w[0], w[1], d.blocks[c.src], w[2], w[3]))
        ratio = master._ratio
        self.plan = plan = [(b, ratio[b.name], tuple(wires[b.name]), b.feedthrough)
                            for b in blocks]
        # 'iterate' is Gauss-Seidel with the loops solved where Gauss-Seidel refuses them
        self.gauss_seidel = gs = master.scheme != "jacobi"
        # Gauss-Seidel wires a feedthrough block's inputs before its output, with values
        # final for t_k: its step needs no second wiring, and a block whose do_step is
        # Block's no-op (gains, sums) no step call at all; nor does such a block with no
        # inputs (sources), in either scheme.
        self.stepped = [(b, n, () if gs and ft else ws, ft) for b, n, ws, ft in plan
                        if not (type(b).do_step is Block.do_step and (not ws or gs and ft))]
        # The output pass's wires: a feedthrough block's, in Gauss-Seidel only; a loop is
        # one entry that solves it.
        self.loops: list[AlgebraicLoop] = []
        by_name = {b.name: (b, n, ws if gs and ft else ()) for b, n, ws, ft in plan}
        self.outputs: list[tuple] = []
        for g in master.groups:
            if len(g) == 1 and not master._is_loop(g):
                self.outputs.append(by_name[g[0]])
                continue
            loop = self._loop([d.blocks[n] for n in g], lambda b, t: b.output(t))
            self.loops.append(loop)
            self.outputs.append((_LoopStep(loop, self, ratio), 1, ()))
        self.check = _OutputCheck(blocks) if master.check_outputs else None
        self.current: Block | None = None
        self.k = 0
        self.initialization: dict = {}

    def _loop(self, members: list[Block], evaluate) -> AlgebraicLoop:
        m = self.master
        return AlgebraicLoop(members, [w for b in members for w in self.full[b.name]],
                             tol=m.loop_tol, max_iter=m.loop_max_iter, relax=m.loop_relax,
                             evaluate=evaluate,
                             # our own stateful blocks may change state in their output (a
                             # jump, a controller's last input): each evaluation starts
                             # from the state before the solve. An FMU's does not (FMI
                             # allows setting inputs and reading outputs again).
                             restore=[b for b in members if isinstance(b, Modal) or (
                                 not b.stateless and b.supports_rollback
                                 and not isinstance(b, Initializable))],
                             label=" -> ".join(b.name for b in members + members[:1]))

    def initialize(self, t0: float) -> None:
        """Initialise every block at ``t0``: the FMUs (two-phase blocks) together, with
        their connected inputs set from their sources at ``t0`` (see :class:`Master`)."""
        master, d = self.master, self.master.diagram
        # (two_phase first: a protocol's isinstance costs tens of us a block, every run)
        two = {b.name for b in self.blocks
               if getattr(b, "two_phase", False) and isinstance(b, Initializable)}
        if master.initialization == "start" or not two:
            for b in self.blocks:
                self.current = b
                b.initialize(t0)
            self.current = None
            self.initialization = {"mode": master.initialization}
            return
        for b in self.blocks:
            self.current = b
            if b.name in two:
                b.enter_initialization(t0)  # type: ignore[attr-defined]
            else:
                b.initialize(t0)
        # the blocks the FMUs' inputs depend on, and the FMUs
        need, todo = set(two), list(two)
        src_of: dict[str, set[str]] = {n: set() for n in d.blocks}
        for c in d.connections:
            src_of[c.dst].add(c.src)
        while todo:
            for s in src_of[todo.pop()]:
                if s not in need:
                    need.add(s)
                    todo.append(s)

        def depends(b: Block) -> bool:
            return b.initial_feedthrough if b.name in two else b.feedthrough  # type: ignore

        def evaluate(b: Block, t: float) -> None:
            if b.name in two:
                b.initial_output(t)  # type: ignore[attr-defined]
            else:
                b.output(t)

        names = [n for n in master.order if n in need]
        # Our own blocks are evaluated here only to give the FMUs their inputs: their
        # state goes back to where it was, so the first output pass at t0 is the first
        # for them (a controller that acts in its output acts once).
        probed = [(b, b.get_state()) for b in (d.blocks[n] for n in names)
                  if b.name not in two and not b.stateless and b.supports_rollback]
        stats: list[LoopStats] = []
        for g in schedule(d.blocks, d.connections, names, depends):
            members = [d.blocks[n] for n in g]
            self.current = members[0]
            if is_loop(g, d.blocks, d.connections, depends):
                loop = self._loop(members, evaluate)
                loop.solve(t0)
                stats.append(loop.stats)
            else:
                for _, u, ip, _, y, op in self.full[g[0]]:
                    u[ip] = y[op]
                evaluate(members[0], t0)
        for b, state in probed:
            self.current = b
            b.set_state(state)
        for b in self.blocks:
            if b.name in two:
                self.current = b
                b.exit_initialization()  # type: ignore[attr-defined]
        self.current = None
        self.initialization = {
            "mode": "connected", "evaluated": len(names),
            "loops": [dict(s.as_dict(), **s.last) for s in stats],
            "converged": True}

    def output(self, k: int, t: float) -> None:
        """The output pass of step ``k`` at ``t``, and the output check."""
        check, current = self.check, None
        self.k = k
        try:
            for current, n, ws in self.outputs:
                if n != 1 and k % n:
                    continue
                for u, ip, y, op in ws:
                    u[ip] = y[op]
                current.output(t)
        except BaseException as exc:
            self.current = current
            if check is not None:
                check.blame(t, k, current, exc)
            raise
        if check is not None:
            check(t, k)

    def step(self, k: int, t: float, h: float) -> None:
        """The step pass of step ``k`` from ``t`` (``h``: the base step)."""
        gauss_seidel, current = self.gauss_seidel, None
        try:
            for current, n, ws, _ in self.stepped:
                if n != 1 and k % n:
                    continue
                if gauss_seidel:
                    for u, ip, y, op in ws:
                        u[ip] = y[op]
                else:
                    for u, ip, y, op in ws:
                        u[ip] = y[op].copy()
                current.do_step(t, n * h)
        except BaseException:
            self.current = current
            raise


def recorded_samples(n_steps: int, every: int) -> int:
    """The samples a run of ``n_steps`` steps records, every ``every``-th step and the
    last (counted without allocating them)."""
    return n_steps // every + 1 + (1 if n_steps % every else 0)


class _Run:
    """One run of a :class:`Master`: its passes, trace and position, and the three steps of
    a macro step (output pass, record, step pass). :meth:`Master.run` owns the status
    around it."""

    def __init__(self, master: Master, n_steps: int):
        self.master, self.n_steps = master, n_steps
        h, t0 = master.step, master.t0
        self.passes = _Passes(master)
        self.blocks, self.plan = self.passes.blocks, self.passes.plan
        # t0 + h * k, in place: one array, not three temporaries of the run's length
        self.times = np.arange(n_steps + 1, dtype=float)
        self.times *= h
        self.times += t0
        # every record_every-th step and the last (every step: the times themselves, no copy)
        kept = master._recorded_steps(n_steps) if master.record_every > 1 else \
            slice(0, n_steps + 1)
        n_kept = len(self.times[kept])
        # Streamed (master.stream_to, above its size): the arrays below are a buffer of
        # `chunk` samples, appended to the store whenever it is full; `base` samples are
        # in the store. In memory: they hold every sample and never fill.
        samples, _, nbytes = master._trace_size(n_steps)
        self.store: NpzStore | None = None
        rows = n_kept
        if master._streams(nbytes):
            per = max(1, nbytes // max(1, samples))
            rows = min(n_kept, master.stream_chunk or max(1, _CHUNK_BYTES // per))
        self.chunk, self.base = rows if master._streams(nbytes) else n_kept + 1, 0
        # a port whose array holds objects (an FMU's String/Binary) records objects
        self.trace = trace = Trace(self.times[kept] if self.chunk > n_kept else
                                   np.zeros(rows), {
            a: np.zeros((rows, *shape), dtype=master.record_dtype)
            if isinstance(y, _Watch) or _numeric(y[p]) else
            np.empty((rows, *shape), dtype=object) for a, y, p, shape in master._record})
        self.rec = [(trace.signals[a], y, p) for a, y, p, _ in master._record]
        trace.labels.update(master._labels)
        for a in master._automata:
            # A family of N instances records (K, N) modes and jump counters.
            shape = (rows, *np.shape(a.mode_index))
            trace.modes[a.name] = np.zeros(shape, dtype=int)
            trace.jump_counts[a.name] = np.zeros(shape, dtype=int)
            trace.mode_names[a.name] = list(a.mode_names)
        if self.chunk <= n_kept:
            self.buffers = {"t": trace.t, **trace.signals,
                            **{f"{n}.mode": v for n, v in trace.modes.items()},
                            **{f"{n}.j": v for n, v in trace.jump_counts.items()}}
            self.store = NpzStore.create(master.stream_to,  # type: ignore[arg-type]
                                         {n: (v.shape[1:], v.dtype)
                                          for n, v in self.buffers.items()}, n_kept)
        self.autos = [(a, trace.modes[a.name], trace.jump_counts[a.name])
                      for a in master._automata]
        self.bar = _bar(n_steps, master.progress)
        # Where the run is: the step and its time, the samples kept (the block being
        # called: :attr:`current`).
        self.k, self.t, self.n_rec = 0, t0, 0
        self.before = 0  # the samples kept before step k (a failed step's partial trace)
        self.wall = time.perf_counter()
        self.closed = False
        self.loop: str | None = None  # the compiled loop that ran the steps, if one did
        self._call: tuple | None = None  # a compiled loop's call in progress
        #: the native steps of this run (None: Python's; see automaton.chain)
        self.native = None

    @property
    def current(self) -> Block | None:
        """The block being called when the run stopped (None between calls); during a
        compiled loop's call, the block it calls (for another thread)."""
        call = self._call
        if call is not None and self.passes.current is None:
            live = getattr(call[0], "live", None)
            if live is not None:
                return live()[1]
        return self.passes.current

    def samples(self) -> int:
        """The samples recorded so far, each whole (for another thread: during a compiled
        loop's call, those of the call so far too, their times in the buffer)."""
        call = self._call
        if call is None or getattr(call[0], "live", None) is None:
            return self.n_rec
        fast, k0, row, n0 = call
        done = fast.live()[0]
        self._stream_times(k0, row, done)
        return n0 + done

    def initialize(self) -> None:
        self.passes.initialize(self.master.t0)

    def steps(self) -> None:
        """The macro steps: output pass, record, step pass. The loop keeps its state in
        locals (the hot path) and leaves it on ``self`` only when it stops. A compiled
        loop that takes the whole diagram (:func:`register_loop`) runs them instead."""
        for factory in _LOOPS:
            fast = factory(self)
            if fast is not None:
                self.loop = getattr(fast, "name", type(fast).__name__)
                return self._fast_steps(fast)
        master, passes, rec, autos, bar = self.master, self.passes, self.rec, self.autos, self.bar
        watches = list(master._watches.values())
        for w in watches:
            w.reset()
        n_steps, plan = self.n_steps, self.plan
        located = bool(master._located) or master._hybrid is not None
        step_events = master._step_with_events if master._hybrid is None else \
            master._hybrid.step
        output, step = passes.output, passes.step
        t0, h, every = master.t0, master.step, master.record_every
        k, t, n_rec, before = 0, t0, 0, 0
        # streamed: sample n_rec goes to row n_rec - base of the buffers (see __init__)
        chunk, base = self.chunk, 0
        store = self.store
        tbuf = self.trace.t if store is not None else None
        native: Any = None  # the NativeStep, from the second step on (automaton.chain)
        nrow, start = np.zeros(1, dtype=np.int64), 1
        master.native_steps = 0
        try:
            for k in range(n_steps + 1):
                t = t0 + k * h
                before = n_rec
                if native is not None:  # output and record natively (D33)
                    keep = every == 1 or k % every == 0 or k == n_steps
                    row = nrow[0] = n_rec - base
                    native.macro(k, t, t0 + (k - 1) * h, k == start, keep)
                    if keep:
                        n_rec += 1
                        if tbuf is not None:  # streamed: into the buffer, out when full
                            tbuf[row] = t
                            if row + 1 == chunk and store is not None:  # (written meanwhile)
                                store.append(self.buffers, chunk, background=True)
                                base = self.base = n_rec
                        self.n_rec = n_rec
                    if k == n_steps or master._stop_requested:
                        break
                    if bar.enabled:
                        bar.update(1)
                    continue
                output(k, t)
                if every == 1 or k % every == 0 or k == n_steps:
                    for w in watches:
                        w.refresh()
                    row = n_rec - base
                    for arr, y, p in rec:
                        arr[row] = y[p]
                    for a, marr, jarr in autos:
                        marr[row] = a.mode_index
                        jarr[row] = a.jump_count
                    if tbuf is not None:
                        tbuf[row] = t
                    n_rec += 1
                    if row + 1 == chunk and store is not None:
                        store.append(self.buffers, chunk, background=True)
                        base = self.base = n_rec
                    self.n_rec = n_rec
                if k == n_steps or master._stop_requested:
                    break
                if located:
                    step_events(plan, k, t, h)
                else:
                    step(k, t, h)
                if bar.enabled:
                    bar.update(1)
                if k == 0 and master.native:  # from the second step on, natively
                    from .chain import NativeStep

                    native = NativeStep.build(master, passes, rec, autos, nrow, _OutputCheck)
                    self.native = native
        finally:
            if native is not None and native.failed_in_step:
                # it failed in the step pass of the step before, as Python would report it
                # (whose sample, if it was recorded, is not among those before it)
                k, t = k - 1, t0 + (k - 1) * h
                before -= 1 if self.recorded(k) else 0
            self.k, self.t, self.before = k, t, before
            if native is not None:
                native.finish()
                master.native_steps = max(k - start + 1, 0)

    def recorded(self, k: int) -> bool:
        """Whether step ``k``'s sample is recorded (every ``record_every``-th, the last)."""
        every = self.master.record_every
        return every == 1 or k % every == 0 or k == self.n_steps

    def _fast_steps(self, fast) -> None:
        """The macro steps through a compiled loop (:func:`register_loop`), in calls of
        about :data:`_FAST_CALL_S` seconds at most that end where the stream's buffer fills, so
        that the progress bar, a stop request and the stream see every call's end. The
        loop keeps ``k``, ``t``, ``n_rec`` and ``before`` as :meth:`steps` does; when it
        raises, it has set them (and ``passes.current``) where the failure was."""
        master, n_steps, bar = self.master, self.n_steps, self.bar
        k, step_first, most = 0, False, _FAST_STEPS
        while True:
            room = self.chunk - (self.n_rec - self.base)
            k1 = _chunk_end(k, room, master.record_every, n_steps, most)
            began, n0, row = time.perf_counter(), self.n_rec, self.n_rec - self.base
            self._call = (fast, k, row, n0)
            try:
                recorded = fast.advance(self, k, k1, step_first, row)
            except BaseException:
                self._call = None
                self._stream_times(k, row, self.n_rec - n0)  # the loop set n_rec
                raise
            self._call = None
            self._stream_times(k, row, recorded)
            if time.perf_counter() - began < _FAST_CALL_S / 2 and most < 2**24:
                most *= 2  # cheap steps: longer calls, each still within _FAST_CALL_S
            self.k, self.t = k1, master.t0 + k1 * master.step
            self.before = self.n_rec + recorded - (1 if self.recorded(k1) else 0)
            self.n_rec += recorded
            if self.n_rec - self.base == self.chunk and self.store is not None:
                self.store.append(self.buffers, self.chunk)
                self.base = self.n_rec
            if bar.enabled:
                bar.update(k1 - k + (1 if step_first else 0))  # the step passes run
            if k1 == n_steps or master._stop_requested:
                return
            k, step_first = k1 + 1, True

    def _stream_times(self, k0: int, row: int, count: int) -> None:
        """Streamed: the times of the ``count`` samples a compiled loop recorded from step
        ``k0`` on, into the buffer from ``row`` (computed as the master's loop does)."""
        if self.store is None or count <= 0:
            return
        m = self.master
        every = m.record_every
        first = -(-k0 // every) * every
        ks = first + every * np.arange(count)
        ks[-1] = min(ks[-1], self.n_steps)  # the last step is recorded too
        self.trace.t[row:row + count] = m.t0 + ks * m.step

    def partial(self) -> Trace:
        """The trace of a failed run, up to the failing step."""
        self.close()
        if self.store is not None:
            return self._sealed(self._stored(self.before))
        return self.trace.truncated(self.before)

    def _stored(self, rows: int, flush: bool = True) -> Trace:
        """Streamed: the trace of the first ``rows`` samples, its arrays read from the
        store (the buffer's samples written first, and, with ``flush`` False, without
        moving the writer on: from another thread, :meth:`Master.snapshot`)."""
        store, base = self.store, self.base
        assert store is not None
        if rows > base:
            if flush:
                store.append(self.buffers, rows - base)
                self.base = rows
            else:
                store.write_rows(self.buffers, rows - base, base)
        tr = self.trace
        stored: Any = store.stored  # array-likes in the trace's dicts of arrays
        out = Trace(np.asarray(stored("t", rows)),
                    {n: stored(n, rows) for n in tr.signals},
                    {n: stored(f"{n}.mode", rows) for n in tr.modes},
                    {n: stored(f"{n}.j", rows) for n in tr.jump_counts},
                    dict(tr.mode_names), list(tr.jumps), dict(tr.meta), dict(tr.labels),
                    dict(tr.units), dict(tr.fleets))
        out.meta["stream"] = {"path": str(store.path), "chunk_samples": self.chunk}
        return out

    def _sealed(self, trace: Trace) -> Trace:
        """The streamed ``trace`` with its file made a complete ``.npz`` (its header and
        directory written; its times where they were streamed)."""
        from .trace_stream import save_stored_npz

        assert self.store is not None
        save_stored_npz(trace, trace.meta["stream"]["path"],
                        t=self.store.stored("t", len(trace.t)))
        return trace

    def _meta(self, trace: Trace, t_stop: float, stopped: bool, end: dict) -> Trace:
        m = self.master
        if m.record_every != 1 or m.record_dtype != "float64":
            trace.meta.update(record_every=m.record_every, record_dtype=m.record_dtype)
        trace.meta.update(step=m.step, t0=m.t0, t_stop=t_stop, scheme=m.scheme,
                          wall_time_s=time.perf_counter() - self.wall, stopped=stopped, end=end)
        if self.passes.initialization:
            trace.meta["initialization"] = self.passes.initialization
        if self.passes.loops:
            trace.meta["loops"] = [lp.stats.as_dict() for lp in self.passes.loops]
        if self.loop is not None:
            trace.meta["compiled_loop"] = self.loop
        return trace

    def completed(self) -> Trace:
        """The trace of a run that reached ``t_stop`` or was asked to stop."""
        self.close()
        k = self.k
        stopped = k < self.n_steps
        if self.store is not None:
            trace = self._stored(self.n_rec)
        else:
            trace = self.trace.truncated(self.n_rec) if stopped else self.trace
        t = float(self.times[k])
        trace = self._meta(trace, t, stopped,
                           {"reason": "stop requested" if stopped else "completed", "t": t})
        return self._sealed(trace) if self.store is not None else trace

    def ended(self, stop: SimulationTerminated) -> Trace:
        """The trace of a run a block ended early, up to its last recorded sample and,
        when the block stopped after it, a sample at its termination time: the stopping
        block's outputs there (set as it stopped), the others' held from the last
        communication point (no other communication point lies between)."""
        # the stop came in the step from t (self.t): the sample goes in the next slot
        n, times, h = self.n_rec, self.trace.t, self.master.step
        if self.store is not None and n - self.base >= self.chunk:  # a full buffer: out
            self.store.append(self.buffers, n - self.base)
            self.base = n
        row = n - self.base  # streamed: its row in the buffer
        # the recorded samples' slots (a thinned trace has fewer than the steps' grid)
        room = len(times) if self.store is None else self.store.members["t"].reserved
        if self.current is not None and 0 < n < room and \
                self.t < stop.t <= self.t + h * (1 + 1e-9):
            times[row] = stop.t
            for arr, y, p in self.rec:
                arr[row] = y[p]
            for a, marr, jarr in self.autos:
                marr[row] = a.mode_index
                jarr[row] = a.jump_count
            self.n_rec = n + 1
        self.close()
        trace = self._stored(self.n_rec) if self.store is not None else \
            self.trace.truncated(self.n_rec)
        t_stop = float(trace.t[-1]) if self.n_rec else self.master.t0
        trace = self._meta(trace, t_stop, False, {"reason": stop.reason, "t": float(stop.t),
                                                   "block": stop.block, "message": str(stop)})
        return self._sealed(trace) if self.store is not None else trace

    def close(self) -> None:
        """After any end (once): the bar closed, the jumps collected, the blocks released."""
        if self.closed:
            return
        self.closed = True
        self.master._stop_requested = False
        self.bar.close()
        if self.master._hybrid is not None:
            self.trace.events.extend(self.master._hybrid.events)
        Master._finish(self.trace, self.autos)
        Master._close(self.blocks)


def _numeric(v) -> bool:
    """False for a port's array of Python objects (str, bytes), True otherwise."""
    return getattr(v, "dtype", None) != np.dtype(object)


class _Transformed:
    """A source's outputs as a transformed wire reads them: ``w[port]`` is
    ``transform(y[port])``, so every wiring statement (``u[ip] = y[op]``) applies a
    connection's transform with no other code on the plain wires' path."""

    __slots__ = ("y", "fn")

    def __init__(self, y: dict, fn):
        self.y, self.fn = y, fn

    def __getitem__(self, port: str) -> np.ndarray:
        return np.asarray(self.fn(self.y[port]), dtype=float)


class _Watch:
    """The recorded variables of one block that are not its outputs (an FMU's locals,
    parameters, calculated parameters, under their FMI names): ``refresh()`` reads them
    all at once (the block's ``variables_reader``), ``w[name]`` gives one."""

    def __init__(self, block: Block):
        self.block = block
        self.names: list[str] = []
        self.values: dict[str, np.ndarray] = {}
        self._read: Any = None

    def reset(self) -> None:
        self._read = None  # a new run: a new instance behind the block

    def refresh(self) -> None:
        if self._read is None:
            self._read = self.block.variables_reader(self.names)  # type: ignore[attr-defined]
        self.values = self._read()

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[name]


class _LoopStep:
    """An algebraic loop as one entry of the output pass: ``output(t)`` solves it at
    ``t`` with the members due at the pass's step (a sampled member between its samples
    holds its outputs)."""

    def __init__(self, loop: AlgebraicLoop, passes: _Passes, ratio: dict[str, int]):
        self.loop, self.passes = loop, passes
        self.name = loop.label
        self.ratio = {id(b): ratio[b.name] for b in loop.members}
        self.sampled = any(r != 1 for r in self.ratio.values())

    def output(self, t: float) -> None:
        if self.sampled:
            k = self.passes.k
            self.loop.solve(t, lambda b: k % self.ratio[id(b)] == 0)
        else:
            self.loop.solve(t)


class _OutputCheck:
    """The master's check of every output after each output pass: the declared shape
    and finite values.

    One call per step: the compiled check (``check.c``, :data:`CHECK`) reads every
    port's buffer, any strides. Its numpy reference gathers
    the small outputs into one vector whose ``vdot`` with zeros is the finiteness test
    (0*inf and 0*nan are nan, 0*finite is 0) while it is short; the long ones use
    ``np.isfinite``, which stays off BLAS (a threaded dot product stalls on a busy
    machine: 13 ms for 41 000 entries at 1024 agents, against 10 us). Only when a test
    fails does :meth:`precise` walk the blocks in order to name the first block, port
    and index (or accept a value that is not an array of doubles but converts to one).
    """

    SMALL = 4096

    def __init__(self, blocks: list[Block], kernel: str = "auto"):
        self.blocks = blocks
        # ports of objects (an FMU's strings) cannot be non-finite: not checked
        self.ports = [(b, p, port_shape(n)) for b in blocks for p, n in b.outputs.items()
                      if _numeric(b.y.get(p))]
        lib = choose(kernel, CHECK.load, "check")
        self._call = None if lib is None else CHECK_OUTPUTS.bind(
            lib, ports=[(b.y, p) for b, p, _ in self.ports],
            dims=np.array([w for *_, s in self.ports for w in (len(s), *s)], dtype=np.int64))
        small = [(b.y, p, s) for b, p, s in self.ports if math.prod(s) <= self.SMALL]
        self.small = [(y, p) for y, p, _ in small]
        self.shapes = [s for *_, s in small]
        self.large = [(b.y, p) for b, p, s in self.ports if math.prod(s) > self.SMALL]
        self.zero = np.zeros(sum(math.prod(s) for s in self.shapes))

    def __call__(self, t: float, k: int) -> None:
        if self._call is not None:
            if self._call() >= 0:
                self.precise(t, k)
            return
        vals = [y[p] for y, p in self.small]
        try:
            ok = [v.shape for v in vals] == self.shapes
        except AttributeError:  # not an array: the precise check converts it
            ok = False
        if ok and vals:
            cat = np.concatenate(vals, axis=None)
            # a long vdot goes to a threaded BLAS, which stalls on a busy machine
            ok = np.vdot(cat, self.zero) == 0.0 if cat.size <= self.SMALL else \
                bool(np.isfinite(cat).all())
        if ok:
            ok = all(np.isfinite(y[p]).all() for y, p in self.large)
        if not ok:
            self.precise(t, k)

    def blame(self, t: float, k: int, failed: Block | None, exc: BaseException) -> None:
        """A block failed in the output pass (raised, or asked to stop): if an output
        computed before it in this pass is bad, that is the cause; raise its error."""
        try:
            self.precise(t, k, upto=failed)
        except SimulationError as bad:
            raise bad from exc

    def precise(self, t: float, k: int, upto: Block | None = None) -> None:
        """Raise for the first bad output in evaluation order (up to block ``upto``,
        excluded: the outputs of this pass so far)."""
        for b, port, shape in self.ports:
            if b is upto:
                return
            v = b.y[port]
            if not isinstance(v, np.ndarray):
                v = np.asarray(v, dtype=float)
            if v.shape != shape:
                raise SimulationError(f"block {b.name!r} set output {port!r} with shape "
                                      f"{v.shape}; its port declares {shape} (t = {t:.6g} s, "
                                      f"step {k}).", t=t, block=b.name, port=port)
            if not np.isfinite(v).all():
                index = tuple(int(i) for i in np.argwhere(~np.isfinite(v))[0])
                at = f" at index {index}" if v.ndim > 1 else ""
                raise SimulationError(f"block {b.name!r} set output {port!r} to a non-finite "
                                      f"value{at} at t = {t:.6g} s (step {k}): {v!r}.", t=t,
                                      block=b.name, port=port, index=index)


#: The arguments of ``k_check_outputs`` (``check.c``): the ports, a list of 2-tuples
#: (dict y, key), and per port its ndim then its shape (int64); the index of the first
#: port that fails, or -1.
CHECK_OUTPUTS = Signature("k_check_outputs", "PyObject *ports; const int64_t *dims",
                          lowest=-1)
#: The compiled output check (built against this interpreter: it reads the ports' buffers).
CHECK = Library("check", [Path(__file__).resolve().parent / "check.c"], [CHECK_OUTPUTS],
                python=True)


def _check_selftest() -> None:
    """The compiled check says what numpy's says, for finite, NaN and inf outputs."""
    rng = np.random.default_rng(0)
    for value in (rng.normal(size=(3, 2)), np.array([[1.0, 2.0], [np.nan, 0.0], [0.0, 1.0]]),
                  np.full((3, 2), np.inf)):
        errors: list[str | None] = []
        for kernel in ("c", "numpy"):
            b = Block("b", outputs={"y": (3, 2)})
            b.y["y"] = value
            try:
                _OutputCheck([b], kernel)(0.5, 3)
                errors.append(None)
            except Exception as exc:  # noqa: BLE001 - compared below
                errors.append(str(exc))
        if errors[0] != errors[1]:
            raise ValueError(f"the output check says {errors[0]!r}, numpy {errors[1]!r}")


register("check", CHECK, ["k_check_outputs"], "hycosim.automaton.master._OutputCheck",
         selftest=_check_selftest)


def simulate(diagram: Diagram, step: float, t_stop: float, **kwargs) -> Trace:
    """Shorthand for ``Master(diagram, step, **kwargs).run(t_stop)``."""
    return Master(diagram, step, **kwargs).run(t_stop)


def _bar(total: int, enabled: bool | None) -> Progress:
    """The run's progress: by default only on a terminal and for 10 000 steps or more."""
    if enabled is None:
        enabled = total >= 10_000 and sys.stderr.isatty()
    return Progress(total, "simulate", "step", enabled=enabled, interval=1.0)
