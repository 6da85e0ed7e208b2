"""FMI 3.0 Scheduled Execution FMUs as blocks: the importer, not the FMU, owns time, and
runs the FMU's model partitions one by one (``fmi3ActivateModelPartition``) at the ticks
of their input Clocks.

Over each step from ``t`` to ``t + h`` the block activates, in time order, every input
Clock tick in ``[t, t + h)``:

* a time-based input Clock at the times the modelDescription and the FMU give it
  (periodic: ``t_start + shift + k interval``, its interval and shift from
  ``intervalDecimal`` / ``shiftDecimal`` or asked in initialisation; countdown and
  changing: the interval the FMU announces, relative to the activation it follows);
* a triggered input Clock when its clock port ticked since the last communication point
  (at ``t``: the diagram's values are known at the communication points).

Ticks at the same time run in the order of their Clocks' ``priority`` (FMI 3.0: the
lower value first, 0 the highest), then in declaration order: the simulation algorithm
FMI 3.0 describes, without preemption (a partition runs to its end). Before an
activation the partition's clocked inputs are set, after it its clocked outputs read;
an output Clock the FMU signals through the clock-update callback is read there
(``fmi3GetClock``) and counted on its port with its clocked outputs, and a changed
countdown interval schedules that Clock's next tick. Non-clocked inputs are set and
outputs read at the communication points. ``activations`` lists ``(time, clock)`` in the
order run, ``clock_ticks`` every Clock's tick times.
"""

from __future__ import annotations

import ctypes
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .block import _FMUBase
from .events import _CHANGED, _tol
from .variables import convert_value

__all__ = ["FMUScheduledBlock"]


class FMUScheduledBlock(_FMUBase):
    """An FMI 3.0 Scheduled Execution FMU in a diagram (see the module docstring).

    Parameters
    ----------
    name, path, inputs, outputs, parameters, logging, group_arrays
        As for :class:`~components.fmi.block.FMUBlock`. The triggered input Clocks and
        the output Clocks are clock ports named as the variables
        (:attr:`~automaton.block.Block.clock_inputs`, ``clock_outputs``), the clocked
        variables ports of one whole variable each.
    """

    _interface = "se"

    def __init__(self, name: str, path: str | Path, *,
                 inputs: Mapping[str, str | Sequence[str]] | None = None,
                 outputs: Mapping[str, str | Sequence[str]] | None = None,
                 parameters: Mapping[str, Any] | None = None, logging: bool = False,
                 group_arrays: bool = False):
        super().__init__(name, path, inputs=inputs, outputs=outputs, parameters=parameters,
                         logging=logging, group_arrays=group_arrays)
        #: (time, input Clock) of every model partition activated, in the order run
        self.activations: list[tuple[float, str]] = []
        order = {c: k for k, c in enumerate(self.clocks)}
        # ticks at one time: by priority (0 first), then as declared
        self._rank = {c.name: (c.priority if c.priority is not None else 2**32, order[c.name])
                      for c in self.clocks.values()}
        self._now = 0.0
        self._se_error: BaseException | None = None

    # -- lifecycle ----------------------------------------------------------------------------
    def initialize(self, t0: float) -> None:
        self.enter_initialization(t0)
        self._exit_initialization()

    def enter_initialization(self, t0: float) -> None:
        """Instantiate for scheduled execution, set the start values, enter
        initialisation mode."""
        self._instantiate(t0)
        self._t0 = float(t0)
        self._events_reset(t0)
        self.activations = []
        self._se_error = None

    def initial_output(self, t: float) -> None:
        self._push_inputs()
        self._pull_outputs()

    def exit_initialization(self) -> None:
        self._push_inputs()
        self._exit_initialization()

    def _exit_initialization(self) -> None:
        fmu = self._live()
        self._clock_timing()  # the periodic Clocks' timing, the first countdown intervals
        self._call("fmi3ExitInitializationMode", fmu.exitInitializationMode)
        self._condition = "running"

    # -- block protocol -----------------------------------------------------------------------
    def output(self, t: float) -> None:
        if self.feedthrough:
            self._push_inputs()
        self._pull_outputs()
        self.y.update(self._ev_y)

    def do_step(self, t: float, h: float) -> None:
        """Activate the input Clocks' ticks in ``[t, t + h)`` in time and priority order."""
        self._push_inputs()
        t_end, u = t + h, self.u
        pending = []
        for p in self._clock_in:  # triggered Clocks whose port ticked: at t
            x = float(u[p][0])
            if x != self._seen[p]:
                self._seen[p] = x
                pending.append(p)
        time_based = {c.name: c for c in self._time_clocks}
        while True:
            due = [(tk, self._rank[n], n) for n, tk in self._schedule.next.items()
                   if tk < t_end - _tol(t_end)] + [(t, self._rank[p], p) for p in pending]
            if not due:
                return
            tk, _, n = min(due)
            if n in time_based:
                self._schedule.ticked(time_based[n])
            else:
                pending.remove(n)
            self._activate(n, max(tk, t))

    def _activate(self, clock: str, t: float) -> None:
        fmu = self._live()
        live = [(p, var) for p, var in self._clocked_in if _of(var, clock)]
        if live:
            self._set_values({var.name: convert_value(p, var, self.fmi, list(self.u[p]),
                                                       self.size_of(var)) for p, var in live})
        self._now, self._se_error = t, None
        self._call("fmi3ActivateModelPartition", fmu.fmi3ActivateModelPartition,
                   fmu.component, self.clocks[clock].vr, t)
        if self._se_error is not None:
            err, self._se_error = self._se_error, None
            raise err
        self.activations.append((t, clock))
        self.clock_ticks[clock].append(t)
        for p, var in self._clocked_out:
            if _of(var, clock):
                self._ev_y[p] = np.array(self.get_value(var.name), dtype=float)

    def _clock_update(self, env) -> None:
        """The FMU's clock-update callback (in Clock Update Mode): its output Clocks that
        ticked (with their clocked outputs) and the changed countdown intervals. An error
        here is kept and raised after the activation returns (a ctypes callback cannot
        raise into C)."""
        try:
            t, fmu = self._now, self._live()
            if self._clock_out:
                n = len(self._clock_out)
                vr = (ctypes.c_uint32 * n)(*[self.clocks[c].vr for c in self._clock_out])
                state = (ctypes.c_bool * n)()
                self._call("fmi3GetClock", fmu.fmi3GetClock, fmu.component, vr, n, state)
                for c, on in zip(self._clock_out, state, strict=True):
                    if on:
                        self._out_count[c] += 1
                        self.clock_ticks[c].append(t)
                        self._ev_y[c] = np.array([float(self._out_count[c])])
                        for p, var in self._clocked_out:
                            if _of(var, c):
                                self._ev_y[p] = np.array(self.get_value(var.name), dtype=float)
            aperiodic = [k for k in self._time_clocks if not k.periodic]
            for k, (interval, q) in zip(aperiodic, self._intervals(aperiodic), strict=True):
                if q == _CHANGED:
                    self._schedule.announce(k, t, interval)
        except BaseException as exc:  # noqa: BLE001 - raised after the activation
            self._se_error = exc

    # -- rollback -----------------------------------------------------------------------------
    def get_state(self):
        return self._fmu_state(), self._events_state(), len(self.activations)

    def set_state(self, state) -> None:
        fmu_state, events, n = state
        self._restore_fmu_state(fmu_state)
        self._restore_events(events)
        del self.activations[n:]


def _of(var, clock: str) -> bool:
    """Whether ``var`` is clocked by ``clock``."""
    return any(c.name == clock for c in var.clocks)
