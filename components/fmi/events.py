"""FMI 3.0 co-simulation with Event Mode, early return and Clocks, for the FMU block
(:class:`~components.fmi.block.FMUBlock`): the block's side of the
:class:`~automaton.protocols.Eventful` protocol.

Instantiation: with ``event_mode`` (default: what the modelDescription's
``hasEventMode`` says) the FMU is instantiated with ``eventModeUsed`` and, by default,
``earlyReturnAllowed``. ``fmi3DoStep`` may then return before the end of the step at an
event (``eventHandlingNeeded`` at ``lastSuccessfulTime``), and every event goes through
Event Mode: ``fmi3EnterEventMode``, rounds of inputs set / outputs read /
``fmi3UpdateDiscreteStates`` until the FMU needs no other, then ``fmi3EnterStepMode``.
``nextEventTime`` and the next ticks of the time-based input Clocks are the block's time
events.

Who handles the events: under a :class:`~automaton.master.Master` with
``event_location=True`` the master does (it sets ``master_events``): it ends the macro
step of the whole diagram at each event and iterates every block the event concerns
(:mod:`automaton.superdense`). Under any other master the block handles them itself
inside its ``do_step``, its inputs held, and the diagram sees their effect at the next
communication point.

Clocks (with Event Mode only): an output Clock and a triggered input Clock are ports of
their own kind (``clock_outputs`` / ``clock_inputs``), named as the variable, carrying
the number of ticks so far; an input Clock ticks when that number changes (an output
Clock of another FMU, or a hybrid automaton's ``ticks`` port, wired to it). The
time-based input Clocks (periodic, changing, countdown) are not ports: the block
activates them at the times the modelDescription and the FMU give (see
:mod:`components.fmi.clocks`). A clocked variable (one with ``clocks``) is a port of
one whole variable exchanged only while one of its Clocks ticks: set after its input
Clock is activated, read while its Clock is active; between ticks an output port holds
its last value. ``clock_ticks`` lists every Clock's tick times.
"""

from __future__ import annotations

import ctypes
import math
from typing import TYPE_CHECKING, Any

import numpy as np
from hycosim.automaton.exceptions import FMUError, ParameterError

from .clocks import ClockInfo, Schedule, read_clocks
from .variables import Element, convert_value

if TYPE_CHECKING:
    from .ports import _FMUHost
else:
    _FMUHost = object

__all__ = ["FMUEvents"]

#: rounds of one event iteration the block runs by itself before it gives up
MAX_ROUNDS = 100
_CHANGED, _NOT_YET_KNOWN = 2, 0


def _tol(t: float) -> float:
    return 1e-12 * max(1.0, abs(t))


class FMUEvents(_FMUHost):
    """Mixin of the FMU blocks: FMI 3.0 co-simulation Event Mode, early return and Clocks
    (see the module docstring). Expects the block's ``md``, ``fmi``, ``_vars``, ``path``
    and the instance's chokepoint (``_call``, ``_live``)."""

    event_mode = False
    early_return = False
    #: set by a Master with ``event_location=True`` for its run: it handles the events
    master_events = False

    # -- construction -------------------------------------------------------------------------
    def _event_ports(self, ins: dict, outs: dict, want: Any = False, early: Any = None):
        """Resolve ``event_mode`` / ``early_return`` and take the clocked and clock ports
        apart from the value ports ``ins`` / ``outs``: returns ``(ins, outs, clocked and
        clock inputs, clocked and clock outputs)``, each port -> its elements."""
        for param, x in (("event_mode", want), ("early_return", early)):
            if x is not None and not isinstance(x, bool):
                raise ParameterError(f"`{param}` must be True, False or None; got {x!r}.")
        caps = self.md.coSimulation if self._interface == "cs" else None
        has = self.fmi == 3 and bool(getattr(caps, "hasEventMode", False))
        if want is None:
            want = has
        elif want and not has:
            what = "model exchange" if self._interface != "cs" else \
                f"FMI {self.md.fmiVersion} co-simulation"
            raise ParameterError(f"`event_mode`: the FMU {self.path.name!r} does not declare "
                                 f"hasEventMode (Event Mode is FMI 3.0 co-simulation's; this "
                                 f"is {what}); got event_mode=True.")
        if early is None:
            early = want
        elif early and not want:
            raise ParameterError("`early_return` = True needs `event_mode` (an early return "
                                 "ends the step at an event the master then handles); got "
                                 "event_mode=False.")
        self.event_mode, self.early_return = bool(want), bool(early)
        # clocks and clocked variables are ports with Event Mode and in scheduled execution
        ports = self.event_mode or self._interface == "se"
        self.clocks: dict[str, ClockInfo] = read_clocks(self.path) if self.fmi == 3 else {}
        clocked_in = {p: es for p, es in ins.items() if _clocked(es)}
        clocked_out = {p: es for p, es in outs.items() if _clocked(es)}
        for kind, group in (("inputs", clocked_in), ("outputs", clocked_out)):
            for p, es in group.items():
                if not ports:
                    raise ParameterError(f"`{kind}`: port {p!r} maps the clocked variable "
                                         f"{es[0].var.name!r}; clocked variables are exchanged "
                                         f"at their Clocks' ticks, in Event Mode (FMUBlock "
                                         f"with event_mode=True).")
                if len({e.var.name for e in es}) != 1 or len(es) != es[0].size:
                    raise ParameterError(f"`{kind}`: port {p!r} maps part of a clocked variable "
                                         f"or several; a clocked variable is one port, whole.")
        ins = {p: es for p, es in ins.items() if p not in clocked_in}
        outs = {p: es for p, es in outs.items() if p not in clocked_out}
        if ports:  # the clocked variables not mapped by name: ports of their own
            mapped = {es[0].var.name for es in (*clocked_in.values(), *clocked_out.values())}
            for v in self._vars.values():
                if getattr(v, "clocks", None) and v.name not in mapped and \
                        v.causality in ("input", "output") and v.type != "Clock":
                    n = self.size_of(v)
                    (clocked_in if v.causality == "input" else clocked_out)[v.name] = \
                        [Element(v, i, n) for i in range(n)]
        #: clock ports (triggered input Clocks, output Clocks) by name
        self._clock_in = [c.name for c in self.clocks.values()
                          if ports and c.causality == "input" and not c.time_based]
        self._clock_out = [c.name for c in self.clocks.values()
                           if ports and c.causality == "output"]
        self._time_clocks = [c for c in self.clocks.values()
                             if ports and c.causality == "input" and c.time_based]
        extra_in = dict(clocked_in)
        extra_out = dict(clocked_out)
        for names, extra, kind in ((self._clock_in, extra_in, "inputs"),
                                   (self._clock_out, extra_out, "outputs")):
            for clock in names:
                if clock in extra or clock in ins or clock in outs:
                    raise ParameterError(f"`{kind}`: the port name {clock!r} is the FMU's "
                                         f"Clock {clock!r}, a port of its own; map the value "
                                         f"to another name.")
                extra[clock] = [Element(self._vars[clock], 0, 1)]
        self._clocked_in = [(p, es[0].var) for p, es in clocked_in.items()]
        self._clocked_out = [(p, es[0].var) for p, es in clocked_out.items()]
        self.clock_inputs = frozenset(self._clock_in)
        self.clock_outputs = frozenset(self._clock_out)
        self._schedule = Schedule(self._time_clocks)
        self.clock_ticks: dict[str, list[float]] = {}
        self.event_times: list[float] = []
        return ins, outs, extra_in, extra_out

    def _init_event_ports(self) -> None:
        """The clock and clocked ports' arrays: clocks at 0 ticks, clocked inputs at their
        start values, clocked outputs at 0 until their first tick."""
        for p in self._clock_in:
            self.u[p] = np.zeros(1)
        #: the clock outputs' tick counts and the clocked outputs' last values: set in
        #: event mode, published by ``output`` (or at once when the master iterates)
        self._ev_y: dict[str, np.ndarray] = {p: np.zeros(1) for p in self._clock_out}
        for p, var in self._clocked_in:
            start = self.parameters.get(var.name)
            if start is None and var.start is not None:
                start = [float(x) if var.type.startswith("Float") else int(x)
                         for x in str(var.start).split()]
            u = np.zeros(self.size_of(var))
            if start is not None:
                u[:] = (list(start) * len(u))[:len(u)]
            self.u[p] = u
        for p, var in self._clocked_out:
            self._ev_y[p] = np.zeros(self.size_of(var))
        self.y.update(self._ev_y)

    # -- lifecycle ----------------------------------------------------------------------------
    def _events_reset(self, t0: float) -> None:
        self._reached = float(t0)
        self._pending = False
        self._fmu_next = math.inf
        self._active: set[str] = set()   # input Clocks active in this superdense step
        self._set_now: set[str] = set()  # of them, the ones already set (fmi3SetClock)
        self._ticked: set[str] = set()   # output Clocks counted in this superdense step
        self._cause = ""
        self._schedule.reset(t0)
        self._seen = {p: float(self.u[p][0]) for p in self._clock_in}
        self._out_count = dict.fromkeys(self._clock_out, 0)
        for p in self._clock_out:
            self._ev_y[p] = np.zeros(1)
        for p, var in self._clocked_out:
            self._ev_y[p] = np.zeros(self.size_of(var))
        self.y.update(self._ev_y)
        self.clock_ticks = {c: [] for c in self.clocks}
        self.event_times = []

    def _clock_timing(self) -> None:
        """In initialisation mode: the periodic Clocks' intervals and shifts (from the
        modelDescription, or asked when it gives none), the first interval of the
        changing and countdown ones."""
        periodic = [c for c in self._time_clocks if c.periodic]
        ask = [c for c in periodic if c.interval is None]
        asked = dict(zip((c.name for c in ask), self._intervals(ask), strict=True))
        shifts = dict(zip((c.name for c in ask), self._shifts(ask), strict=True))
        for c in periodic:
            interval = c.interval if c.interval is not None else asked[c.name][0]
            shift = c.shift if c.shift is not None else shifts.get(c.name, 0.0)
            self._schedule.periodic(c, interval, shift)
        self._announced(self._schedule.start)

    def _events_after_init(self, t0: float) -> None:
        """FMI 3.0: with Event Mode the FMU leaves initialisation in Event Mode; its
        discrete states are iterated there, then it enters Step Mode."""
        for _ in range(MAX_ROUNDS):
            if not self._update(t0):
                break
        else:
            self._no_fixed_point(t0)
        fmu = self._live()
        self._call("fmi3EnterStepMode", fmu.enterStepMode)

    # -- the Eventful protocol ----------------------------------------------------------------
    def next_event_time(self) -> float:
        """The next time event: the FMU's ``nextEventTime`` or a time-based input Clock's
        next tick (``inf``: none)."""
        return min(self._fmu_next, self._schedule.first())

    def step_reached(self) -> float:
        return self._reached

    def wants_event(self, t: float) -> bool:
        if not self.event_mode or self._fmu is None:
            return False
        tol = _tol(t)
        why = []
        if self._pending:
            why.append("doStep event")
        if self._fmu_next <= t + tol:
            why.append("time event")
        why += [f"clock {c.name}" for c in self._schedule.due(t, tol)]
        u = self.u
        why += [f"clock {p}" for p in self._clock_in if u[p][0] != self._seen[p]]
        self._cause = f"{self.name}: {', '.join(why)}"
        return bool(why)

    def event_cause(self, t: float) -> str:
        return self._cause or f"{self.name}: inputs"

    def enter_event(self, t: float) -> None:
        fmu = self._live()
        self._call("fmi3EnterEventMode", fmu.enterEventMode)
        self.event_times.append(float(t))
        for c in self._schedule.due(t, _tol(t)):  # time-based input Clocks tick now
            self._schedule.ticked(c)
            self._active.add(c.name)
            self.clock_ticks[c.name].append(float(t))

    def event_output(self, t: float) -> None:
        """Input Clocks and inputs set, outputs and output Clocks read, in Event Mode. The
        outputs reach the ports at once when the master iterates the instant; when the
        block handles its events inside its step they wait for the next ``output``."""
        fmu = self._live()
        u, ev = self.u, self._ev_y
        for p in self._clock_in:  # a triggered input Clock ticks when its count changes
            x = float(u[p][0])
            if x != self._seen[p]:
                self._seen[p] = x
                if p not in self._active:
                    self._active.add(p)
                    self.clock_ticks[p].append(float(t))
        new = [n for n in self._active if n not in self._set_now]
        if new:
            vr = (ctypes.c_uint32 * len(new))(*[self.clocks[n].vr for n in new])
            on = (ctypes.c_bool * len(new))(*[True] * len(new))
            self._call("fmi3SetClock", fmu.fmi3SetClock, fmu.component, vr, len(new), on)
            self._set_now.update(new)
        live = [(p, var) for p, var in self._clocked_in if self._ticking(var)]
        if live:
            self._set_values({var.name: convert_value(p, var, self.fmi, list(u[p]),
                                                       self.size_of(var)) for p, var in live})
        self._push_inputs()
        if self.master_events:
            self._pull_outputs()
        if self._clock_out:
            n = len(self._clock_out)
            vr = (ctypes.c_uint32 * n)(*[self.clocks[c].vr for c in self._clock_out])
            state = (ctypes.c_bool * n)()
            self._call("fmi3GetClock", fmu.fmi3GetClock, fmu.component, vr, n, state)
            for c, on in zip(self._clock_out, state, strict=True):
                if on and c not in self._ticked:
                    self._ticked.add(c)
                    self._out_count[c] += 1
                    self.clock_ticks[c].append(float(t))
                ev[c] = np.array([float(self._out_count[c])])
        for p, var in self._clocked_out:
            if self._ticking(var):
                ev[p] = np.array(self.get_value(var.name), dtype=float)
        if self.master_events:
            self.y.update(ev)

    def event_update(self, t: float) -> bool:
        """One superdense step (``fmi3UpdateDiscreteStates``): True when the FMU needs
        another; the Clocks go inactive with it."""
        need = self._update(t)
        self._active.clear()
        self._set_now.clear()
        self._ticked.clear()
        return need

    def exit_event(self, t: float) -> None:
        fmu = self._live()
        self._call("fmi3EnterStepMode", fmu.enterStepMode)
        self._pending = False
        self._reached = float(t)

    # -- stepping -----------------------------------------------------------------------------
    def _event_do_step(self, t: float, h: float) -> None:
        """``do_step`` with Event Mode: one ``fmi3DoStep`` when the master handles the
        events, else the events handled here (inputs held) until ``t + h``."""
        self._push_inputs()
        if self.master_events:
            self._step3(t, h)
            return
        t_end, tc = t + h, t
        if self.wants_event(tc):
            self._local_event(tc)
        while tc < t_end - _tol(t_end):
            nxt = self.next_event_time()
            goal = min(t_end, nxt) if nxt > tc + _tol(tc) else t_end
            self._step3(tc, goal - tc)
            if self._reached <= tc and not self._pending:
                self._fail("fmi3DoStep made no progress")
                raise FMUError(f"FMU block {self.name!r} ({self.path.name}): doStep from "
                               f"t = {tc:.9g} s returned at {self._reached:.9g} s without an "
                               f"event", function="fmi3DoStep", status="OK", log=self.log)
            tc = self._reached
            if self.wants_event(tc):
                self._local_event(tc)

    def _step3(self, t: float, h: float) -> None:
        fmu = self._fmu
        event, terminate, early, t_last = self._call("fmi3DoStep", fmu.doStep, t, h, True)
        self._intermediate_done(t_last)
        if terminate:
            self._terminated(t_last)
        self._pending = bool(event)
        self._reached = float(t_last) if early else t + h

    def _local_event(self, t: float) -> None:
        self.enter_event(t)
        for _ in range(MAX_ROUNDS):
            self.event_output(t)
            if not self.event_update(t):
                break
        else:
            self._no_fixed_point(t)
        self.exit_event(t)

    # -- rollback -----------------------------------------------------------------------------
    def _events_state(self):
        return (self._reached, self._pending, self._fmu_next, self._schedule.get_state(),
                dict(self._seen), dict(self._out_count),
                {p: v.copy() for p, v in self._ev_y.items()},
                {n: len(v) for n, v in self.clock_ticks.items()}, len(self.event_times))

    def _restore_events(self, state) -> None:
        (self._reached, self._pending, self._fmu_next, sched, seen, count, clocked, ticks,
         n_events) = state
        self._schedule.set_state(sched)
        self._seen, self._out_count = dict(seen), dict(count)
        self._ev_y = {p: v.copy() for p, v in clocked.items()}
        for n, k in ticks.items():
            del self.clock_ticks[n][k:]
        del self.event_times[n_events:]
        self._active, self._set_now, self._ticked = set(), set(), set()

    # -- helpers ------------------------------------------------------------------------------
    def _ticking(self, var) -> bool:
        """Whether one of the Clocks of the clocked variable ``var`` is active now."""
        return any(c.name in self._active or c.name in self._ticked for c in var.clocks)

    def _update(self, t: float) -> bool:
        fmu = self._live()
        need, terminate, _, _, defined, t_next = self._call("fmi3UpdateDiscreteStates",
                                                            fmu.updateDiscreteStates)
        if terminate:
            self._terminated(t)
        self._fmu_next = float(t_next) if defined else math.inf
        self._announced(t)
        return bool(need)

    def _announced(self, t: float) -> None:
        """The changing and countdown input Clocks' intervals, asked in every event mode
        (and in initialisation): a changed one schedules the next tick from ``t``."""
        aperiodic = [c for c in self._time_clocks if not c.periodic]
        for c, (interval, q) in zip(aperiodic, self._intervals(aperiodic), strict=True):
            if q == _CHANGED:
                self._schedule.announce(c, t, interval)

    def _intervals(self, clocks: list[ClockInfo]) -> list[tuple[float, int]]:
        if not clocks:
            return []
        fmu = self._live()
        n = len(clocks)
        vr = (ctypes.c_uint32 * n)(*[c.vr for c in clocks])
        iv, q = (ctypes.c_double * n)(), (ctypes.c_int * n)()
        self._call("fmi3GetIntervalDecimal", fmu.fmi3GetIntervalDecimal, fmu.component, vr,
                   n, iv, q)
        return list(zip(iv, q, strict=True))

    def _shifts(self, clocks: list[ClockInfo]) -> list[float]:
        if not clocks:
            return []
        fmu = self._live()
        n = len(clocks)
        vr = (ctypes.c_uint32 * n)(*[c.vr for c in clocks])
        out = (ctypes.c_double * n)()
        self._call("fmi3GetShiftDecimal", fmu.fmi3GetShiftDecimal, fmu.component, vr, n, out)
        return list(out)

    def _intermediate_done(self, t_last: float) -> None:
        """After fmi3DoStep (co-simulation's intermediate update: FMUIntermediate)."""

    def _no_fixed_point(self, t: float) -> None:
        self._fail("no fixed point of the event iteration")
        raise FMUError(f"FMU block {self.name!r} ({self.path.name}): the event iteration at "
                       f"t = {t:.9g} s found no fixed point in {MAX_ROUNDS} rounds "
                       f"(discreteStatesNeedUpdate stayed true)",
                       function="fmi3UpdateDiscreteStates", status="OK", log=self.log)


def _clocked(elements: list[Element]) -> bool:
    return any(getattr(e.var, "clocks", None) for e in elements)
