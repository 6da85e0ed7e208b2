"""The master's macro step when blocks have events of their own (the
:class:`~automaton.protocols.Eventful` protocol: FMI 3.0 co-simulation FMUs in Event Mode),
with ``event_location=True``.

One macro step from ``t`` to ``t + h`` is cut into pieces at the instants where something
discrete happens, and every block is brought to each of them:

1. At the start of a piece (``tc``) every eventful block whose inputs call for its event
   mode (a clock input that ticked, a time event due) goes through an instant at ``tc``.
2. The piece's goal is ``t + h`` or the earliest time event the eventful blocks announce
   (``next_event_time``: an FMU's ``nextEventTime``, its time-based clocks' next ticks).
   Every block is stepped to it; an eventful block whose ``do_step`` ends earlier (FMI's
   early return with ``eventHandlingNeeded`` at ``lastSuccessfulTime``) moves the goal
   back to that time: the other blocks are rolled back to ``tc`` and stepped to it (the
   block that returned early keeps its step). An eventful block stepped after it in the
   same pass that offers FMI 3.0's intermediate update with early return is asked there
   (``return_by``) to end its step at that time: it keeps its step as well.
3. Guards of located hybrid automata that cross inside the piece are located as
   :meth:`Master._step_with_events` does (rollback, root on the step length); the edge
   fires at its time, which ends the piece there.
4. Otherwise, at the goal, the eventful blocks that want it go through an instant.

An instant at ``t`` is FMI's event iteration across the diagram: the blocks enter their
event mode, then rounds of an output pass at ``t`` (the eventful blocks set their inputs
and input clocks and read their outputs and output clocks; the others compute their
outputs as usual) and a superdense step of every block in event mode
(``fmi3UpdateDiscreteStates``) repeat until none needs another and no other block's
inputs call for its event mode (an output clock that ticks an input clock of another
FMU brings it in); then they leave event mode, the outputs are computed once more, and a
located automaton whose guard now holds (the discrete change enabled it) jumps at ``t``,
which may start another round. Every recorded signal before and after the instant goes
to ``trace.events`` (:class:`~automaton.jump.Event`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .events import bracket_root
from .exceptions import SimulationError
from .jump import Event

if TYPE_CHECKING:
    from .master import Master

__all__ = ["Superdense"]


class Superdense:
    """The pieces and instants of a macro step for a :class:`~automaton.master.Master`
    with eventful blocks (see the module docstring); ``events`` collects the instants
    of a run."""

    #: rounds of an instant (event iterations and the jumps they cause) before the
    #: master gives up on a fixed point
    MAX_ROUNDS = 100

    def __init__(self, master: Master, eventful: list):
        self.master = master
        self.eventful = list(eventful)
        self.events: list[Event] = []
        # each eventful block's input wires (a clock input is read before its step)
        self._wires: dict[int, tuple] = {}
        self._ids = {id(b) for b in self.eventful}
        # the eventful blocks the master can ask to return early (FMI 3.0 intermediate
        # update with early return): an earlier block's event ends their step too
        self._asks = {id(b) for b in self.eventful
                      if getattr(b, "intermediate_update", False)
                      and getattr(b, "early_return", False)}

    def reset(self, plan) -> None:
        """A new run: no events yet; the plan's wires of the eventful blocks."""
        self.events = []
        ids = {id(b) for b in self.eventful}
        self._wires = {id(b): ws for b, _, ws, _ in plan if id(b) in ids}

    # -- a macro step -------------------------------------------------------------------------
    def step(self, plan, k: int, t: float, h: float) -> None:
        m = self.master
        t_end, tc, first = t + h, t, True
        tol = 1e-12 * max(1.0, abs(t_end))
        while True:
            self._instant_if_due(plan, tc)
            snap = [(b, b.get_state()) for b, *_ in plan if not b.stateless]
            before = [(a, a.jump_count, a.armed_phis(tc)) for a in m._located]
            goal = min([t_end] + [x for x in (b.next_event_time() for b in self.eventful)
                                  if x > tc + tol])
            kept: tuple = ()
            while True:
                self._advance(plan, k, tc, goal - tc, first, kept)
                early = [(b.step_reached(), b) for b in self.eventful
                         if b not in kept and b.step_reached() < goal - tol]
                if not early:
                    break
                goal = min(r for r, _ in early)
                kept = tuple(b for r, b in early if r <= goal + tol)
                for b, s in snap:
                    if b not in kept:
                        b.set_state(s)
            m._probe(plan, goal)
            cands = [(a, i, p0) for a, jc, lst in before if a.jump_count == jc
                     for i, p0 in lst if p0 <= 0.0 and a.phi(i, goal) > 0.0]
            if cands:
                te = self._locate(plan, k, tc, goal, first, snap, cands)
                tc, first = te, False
                continue
            due = [b for b in self.eventful if b.wants_event(goal)]
            if due:
                self._instant(plan, goal, due)
            if goal >= t_end - tol:
                return
            tc, first = goal, False

    def _advance(self, plan, k: int, tc: float, dt: float, first: bool, skip: tuple) -> None:
        """Step every block but ``skip`` from ``tc`` by ``dt``; discrete blocks only in the
        first piece (as :meth:`Master._advance`). Once an eventful block has returned
        early in this pass, an eventful block stepped after it that can be asked to
        (FMI 3.0 intermediate update with early return: ``return_by``) ends its step at
        that time too."""
        h = self.master.step
        horizon = tc + dt
        tol = 1e-12 * max(1.0, abs(horizon))
        for b, n, ws, _ in plan:
            if skip and b in skip:
                continue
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
            ask = id(b) in self._asks and horizon < tc + dtb - tol
            if ask:
                b.return_by = horizon
            try:
                b.do_step(tc, dtb)
            finally:
                if ask:
                    b.return_by = math.inf
            if id(b) in self._ids:
                horizon = min(horizon, b.step_reached())

    def _locate(self, plan, k, tc, goal, first, snap, cands) -> float:
        """Locate the first guard crossing in ``(tc, goal]`` (as the master does for
        located automata), fire the edge there, let the blocks its jump concerns go
        through an instant; returns the event's time."""
        m = self.master

        def g(tau: float) -> float:
            for b, s in snap:
                b.set_state(s)
            self._advance(plan, k, tc, tau, first, ())
            m._probe(plan, tc + tau)
            return max(a.phi(i, tc + tau) for a, i, _ in cands)

        g_end = max(a.phi(i, goal) for a, i, _ in cands)
        g_0 = max(p0 for *_, p0 in cands)
        _, tau = bracket_root(g, 0.0, goal - tc, g_0, g_end,
                              m.event_tol * max(1.0, abs(goal)))
        g(tau)  # the event's right side, where the guard holds
        te = tc + tau
        a, i, _ = max(cands, key=lambda c: c[0].phi(c[1], te))
        a.fire(i, te)
        m._probe(plan, te)
        return te

    # -- instants -----------------------------------------------------------------------------
    def _instant_if_due(self, plan, t: float) -> None:
        for b in self.eventful:
            for u, ip, y, op in self._wires.get(id(b), ()):
                u[ip] = y[op]
        due = [b for b in self.eventful if b.wants_event(t)]
        if due:
            self._instant(plan, t, due)

    def _sample(self) -> dict[str, Any]:
        """Every recorded signal now (and each automaton's mode and jump counter)."""
        m = self.master
        for w in m._watches.values():
            w.refresh()
        out: dict[str, Any] = {alias: np.array(y[p], copy=True) for alias, y, p, _ in m._record}
        for a in m._automata:
            out[f"{a.name}.mode"] = np.array(a.mode_index, copy=True)
            out[f"{a.name}.j"] = np.array(a.jump_count, copy=True)
        return out

    def _instant(self, plan, t: float, due: list) -> None:
        """FMI's event iteration at ``t`` across the diagram (see the module docstring),
        recorded as an :class:`Event`."""
        m = self.master
        pre = self._sample()
        entered: list = []
        causes: list[str] = []
        names: list[str] = []
        rounds = 0
        todo = list(due)
        while todo:
            for b in todo:
                causes.append(b.event_cause(t))
                names.append(b.name)
                b.enter_event(t)
                entered.append(b)
            todo = []
            while True:
                self._event_pass(plan, t, entered)
                more = [b for b in self.eventful if b not in entered and b.wants_event(t)]
                if more:  # an input clock ticked or an input changed: it joins the instant
                    for b in more:
                        causes.append(b.event_cause(t))
                        names.append(b.name)
                        b.enter_event(t)
                        entered.append(b)
                    continue
                rounds += 1
                need = [b.event_update(t) for b in entered]
                if not any(need):
                    break
                if rounds >= self.MAX_ROUNDS:
                    self._no_fixed_point(t, [b for b, n in zip(entered, need, strict=True) if n])
            for b in entered:
                b.exit_event(t)
            m._probe(plan, t)
            # a guard that the discrete change enabled: the automaton jumps now
            fired = False
            for a in m._located:
                best = max(((i, p) for i, p in a.armed_phis(t) if p > 0.0),
                           key=lambda c: c[1], default=None)
                if best is not None:
                    a.fire(best[0], t)
                    fired = True
            if fired:
                m._probe(plan, t)
            for b in self.eventful:
                for u, ip, y, op in self._wires.get(id(b), ()):
                    u[ip] = y[op]
            todo = [b for b in self.eventful if b.wants_event(t)]
            if todo:
                rounds += 1
                if rounds >= self.MAX_ROUNDS:
                    self._no_fixed_point(t, todo)
                entered = []
        run = m._run
        self.events.append(Event(float(t), run.n_rec if run is not None else 0,
                                 tuple(dict.fromkeys(names)),
                                 tuple(causes), rounds, pre, self._sample()))

    def _event_pass(self, plan, t: float, entered: list) -> None:
        """The output pass of an instant: the blocks in event mode set their inputs (all
        wired first) and read their outputs; the others as :meth:`Master._probe`."""
        ids = {id(b) for b in entered}
        for b, _, ws, ft in plan:
            if id(b) in ids:
                for u, ip, y, op in ws:
                    u[ip] = y[op]
                b.event_output(t)
            elif b.period is None:
                if ft:
                    for u, ip, y, op in ws:
                        u[ip] = y[op]
                b.output(t)

    @staticmethod
    def _no_fixed_point(t: float, blocks: list) -> None:
        names = ", ".join(repr(b.name) for b in blocks)
        raise SimulationError(f"the event iteration at t = {t:.9g} s found no fixed point "
                              f"after {Superdense.MAX_ROUNDS} rounds: {names} still ask for "
                              f"another superdense step (a discrete loop between blocks?).",
                              t=t, block=blocks[0].name if blocks else None)
