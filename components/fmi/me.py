"""Model-exchange FMUs as blocks: the FMU supplies derivatives and event
indicators, the block integrates them inside its ``do_step``.

Over each communication step the inputs are held (set once at its start);
the integrator is CVODE from SUNDIALS (BDF with root finding, the one fmpy
ships) or, with ``solver="euler"``, forward Euler in fixed sub-steps of
``fixed_step`` with events handled at the end of the sub-step in which an
event indicator changes sign (as fmpy's own fixed-step solver does). Events:

* state events - an event indicator crosses zero (CVODE locates the root to
  about its time tolerance);
* time events - ``nextEventTime`` from the FMU's event iteration; the step is
  split there;
* step events - ``enterEventMode`` from ``completedIntegratorStep``.

At every event the FMU goes to event mode, its discrete states are iterated to
a fixed point, and the integrator restarts. An FMU that asks to terminate
ends the run at its time (:class:`~automaton.exceptions.SimulationTerminated`).
Rollback: the FMU state is serialised (see :class:`FMUBlock`) together with the
event-time bookkeeping; the integrator restarts both when a state is taken and
when it is restored, so a redone step repeats the same numbers bit for bit.
"""

from __future__ import annotations

import ctypes
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from hycosim.automaton.exceptions import FMUError, ParameterError
from hycosim.automaton.validate import positive_float

from .block import _FMUBase

__all__ = ["FMUModelExchangeBlock"]

_SOLVERS = ("cvode", "euler")


class _HeldInputs:
    """fmpy's CVODE wrapper asks an input object to apply inputs at time t; ours
    are held over the step, set once before it."""

    @staticmethod
    def apply(t, *args, **kwargs):
        return None


class FMUModelExchangeBlock(_FMUBase):
    """A model-exchange FMU in a diagram, integrated inside ``do_step``.

    Parameters
    ----------
    name, path, inputs, outputs, parameters, logging, group_arrays
        As for :class:`~components.fmi.block.FMUBlock`.
    solver : {'cvode', 'euler'}
    rtol : float
        Relative tolerance of CVODE (the absolute one is ``rtol`` times the
        states' nominal values).
    max_step : float, optional
        Largest CVODE step (default: unlimited).
    fixed_step : float
        Sub-step of the Euler solver.
    """

    _interface = "me"

    def __init__(self, name: str, path: str | Path, *,
                 inputs: Mapping[str, str | Sequence[str]] | None = None,
                 outputs: Mapping[str, str | Sequence[str]] | None = None,
                 parameters: Mapping[str, Any] | None = None, logging: bool = False,
                 group_arrays: bool = False, solver: str = "cvode", rtol: float = 1e-8,
                 max_step: float | None = None, fixed_step: float = 1e-3):
        if solver not in _SOLVERS:
            raise ParameterError(f"`solver` must be one of {_SOLVERS}; got {solver!r}.")
        super().__init__(name, path, inputs=inputs, outputs=outputs, parameters=parameters,
                         logging=logging, group_arrays=group_arrays)
        self.solver = solver
        self.rtol = positive_float("rtol", rtol)
        self.max_step = np.inf if max_step is None else positive_float("max_step", max_step)
        self.fixed_step = positive_float("fixed_step", fixed_step)
        self.nx = int(self.md.numberOfContinuousStates)
        self.nz = int(self.md.numberOfEventIndicators)
        self._cvode: Any = None  # fmpy.sundials.CVodeSolver while running with CVODE
        self.event_times: list[float] = []  #: times of the state and time events handled

    # -- lifecycle ----------------------------------------------------------------------------
    def initialize(self, t0: float) -> None:
        self.enter_initialization(t0)
        self._exit_initialization()  # the inputs at their start values

    def enter_initialization(self, t0: float) -> None:
        """Instantiate, set the start values and parameters, enter initialisation mode."""
        self._cvode = None
        self._instantiate(t0)
        self._t = float(t0)

    def initial_output(self, t: float) -> None:
        """The outputs in initialisation mode, from the inputs set now."""
        self._push_inputs()
        self._pull_outputs()

    def exit_initialization(self) -> None:
        """Leave initialisation mode with the inputs the master set, iterate the first
        event, start the integrator."""
        self._push_inputs()
        self._exit_initialization()

    def _exit_initialization(self) -> None:
        fmu = self._live()
        t0 = self._t
        self._call(f"fmi{self.fmi}ExitInitializationMode", fmu.exitInitializationMode)
        self._t = float(t0)
        self._next_event = np.inf
        self.event_times = []
        self._event_iteration(t0)
        self._call("enterContinuousTimeMode", fmu.enterContinuousTimeMode)
        self._x = (ctypes.c_double * max(self.nx, 1))()
        self._dx = (ctypes.c_double * max(self.nx, 1))()
        self._z = (ctypes.c_double * max(self.nz, 1))()
        self._z_prev = (ctypes.c_double * max(self.nz, 1))()
        if self.solver == "cvode":
            from fmpy.sundials import CVodeSolver

            dx = fmu.getContinuousStateDerivatives if self.fmi == 3 else fmu.getDerivatives
            self._cvode = self._call(
                "CVodeCreate", CVodeSolver, nx=self.nx, nz=self.nz,
                get_x=fmu.getContinuousStates, set_x=fmu.setContinuousStates, get_dx=dx,
                get_z=fmu.getEventIndicators, get_nominals=fmu.getNominalsOfContinuousStates,
                set_time=fmu.setTime, input=_HeldInputs(), startTime=t0,
                maxStep=self.max_step, relativeTolerance=self.rtol, maxNumSteps=100_000)
        self._condition = "running"

    def _event_iteration(self, t: float) -> None:
        """Iterate the discrete states at an event to a fixed point."""
        fmu = self._live()
        while True:
            if self.fmi == 2:
                need, terminate, _, _, defined, t_next = self._call(
                    "fmi2NewDiscreteStates", fmu.newDiscreteStates)
            else:
                need, terminate, _, _, defined, t_next = self._call(
                    "fmi3UpdateDiscreteStates", fmu.updateDiscreteStates)
            if terminate:
                self._terminated(t)
            if not need:
                break
        self._next_event = float(t_next) if defined else np.inf

    def _event(self, t: float) -> None:
        fmu = self._live()
        self.event_times.append(t)
        self._call("enterEventMode", fmu.enterEventMode)
        self._event_iteration(t)
        self._call("enterContinuousTimeMode", fmu.enterContinuousTimeMode)
        if self._cvode is not None:
            self._cvode.reset(t)

    # -- block protocol -----------------------------------------------------------------------
    def output(self, t: float) -> None:
        fmu = self._live()
        self._call("setTime", fmu.setTime, t)
        if self.feedthrough:
            self._push_inputs()
        self._pull_outputs()

    def do_step(self, t: float, h: float) -> None:
        fmu = self._live()
        self._call("setTime", fmu.setTime, self._t)
        if self.inputs:
            self._push_inputs()
            if self._cvode is not None:
                self._cvode.reset(self._t)  # the held inputs may have jumped
        t_end = t + h
        tol = 1e-12 * max(1.0, abs(t_end))
        while self._t < t_end - tol:
            if self._next_event <= self._t + tol:  # due now (e.g. right after a restore)
                self._event(self._t)
                if self._next_event <= self._t + tol:
                    self._fail("nextEventTime not after the event")
                    raise FMUError(f"FMU block {self.name!r} ({self.path.name}): after the "
                                   f"time event at t = {self._t:.9g} s the FMU's next event "
                                   f"time is {self._next_event:.9g} s, not later.",
                                   log=self.log)
                continue
            t_next = min(t_end, self._next_event)
            time_event = self._next_event <= t_end + tol and t_next == self._next_event
            if self.solver == "cvode":
                state_event, t_ret = self._cvode_step(t_next)
            else:
                state_event, t_ret = self._euler_step(fmu, t_next)
            self._t = t_ret
            self._call("setTime", fmu.setTime, t_ret)
            step_event, terminate = self._call("completedIntegratorStep",
                                               fmu.completedIntegratorStep)
            if terminate:
                self._terminated(t_ret)
            time_event = time_event and abs(t_ret - t_next) <= tol
            if state_event or step_event or time_event:
                self._event(t_ret)
        self._t = t_end if abs(self._t - t_end) <= tol else self._t

    def _cvode_step(self, t_next: float) -> tuple[bool, float]:
        try:
            state_event, _, t_ret = self._cvode.step(self._t, t_next)
        except RuntimeError as exc:
            self._fail("CVODE failed")
            raise FMUError(f"FMU block {self.name!r} ({self.path.name}): {exc}",
                           function="CVode", status="Error", log=self.log) from None
        return bool(state_event), float(t_ret)

    def _euler_step(self, fmu, t_next: float) -> tuple[bool, float]:
        nx, nz = self.nx, self.nz
        x = np.ctypeslib.as_array(self._x)[:nx]
        dx = np.ctypeslib.as_array(self._dx)[:nx]
        z, zp = np.ctypeslib.as_array(self._z)[:nz], np.ctypeslib.as_array(self._z_prev)[:nz]
        if nz:
            self._call("getEventIndicators", fmu.getEventIndicators, self._z_prev, nz)
        hs = min(self.fixed_step, t_next - self._t)
        t_new = self._t + hs
        if nx:
            self._call("getContinuousStates", fmu.getContinuousStates, self._x, nx)
            self._call("getDerivatives", fmu.getContinuousStateDerivatives if self.fmi == 3
                       else fmu.getDerivatives, self._dx, nx)
            x += hs * dx
            self._call("setTime", fmu.setTime, t_new)
            self._call("setContinuousStates", fmu.setContinuousStates, self._x, nx)
        if nz:
            self._call("getEventIndicators", fmu.getEventIndicators, self._z, nz)
            # a zero left by the last event (e.g. the ball put at h = 0) is not a crossing
            return bool(np.any(((zp > 0) != (z > 0)) & (zp != 0))), t_new
        return False, t_new

    # -- integrated by another solver (automaton.protocols.Continuous) ------------------------
    @property
    def n_states(self) -> int:
        return self.nx

    @property
    def n_indicators(self) -> int:
        return self.nz

    def continuous_states(self) -> np.ndarray:
        fmu = self._live()
        if self.nx:
            self._call("getContinuousStates", fmu.getContinuousStates, self._x, self.nx)
        return np.array(self._x[:self.nx], dtype=float)

    def set_continuous(self, t: float, x) -> None:
        fmu = self._live()
        self._t = float(t)
        self._call("setTime", fmu.setTime, self._t)
        if self.nx:
            self._x[:self.nx] = list(np.asarray(x, dtype=float))
            self._call("setContinuousStates", fmu.setContinuousStates, self._x, self.nx)

    def state_derivatives(self) -> np.ndarray:
        fmu = self._live()
        if self.inputs:
            self._push_inputs()
        if self.nx:
            self._call("getDerivatives", fmu.getContinuousStateDerivatives if self.fmi == 3
                       else fmu.getDerivatives, self._dx, self.nx)
        return np.array(self._dx[:self.nx], dtype=float)

    def event_indicators(self) -> np.ndarray:
        fmu = self._live()
        if self.nz:
            self._call("getEventIndicators", fmu.getEventIndicators, self._z, self.nz)
        return np.array(self._z[:self.nz], dtype=float)

    def next_event_time(self) -> float:
        return float(self._next_event)

    def handle_event(self, t: float) -> None:
        """Event mode at ``t`` with the inputs set now; the discrete states iterated."""
        fmu = self._live()
        if self.inputs:
            self._push_inputs()
        self.event_times.append(float(t))
        self._call("enterEventMode", fmu.enterEventMode)
        self._event_iteration(t)

    def resume(self, t: float) -> None:
        """Back to continuous time after an event (:meth:`handle_event`)."""
        fmu = self._live()
        self._call("enterContinuousTimeMode", fmu.enterContinuousTimeMode)
        self._t = float(t)

    def completed_step(self) -> bool:
        """``completedIntegratorStep``: True when the FMU asks for an event now."""
        fmu = self._live()
        step_event, terminate = self._call("completedIntegratorStep",
                                           fmu.completedIntegratorStep)
        if terminate:
            self._terminated(self._t)
        return bool(step_event)

    # -- rollback -----------------------------------------------------------------------------
    def get_state(self):
        state = (self._fmu_state(), self._t, self._next_event, len(self.event_times))
        if self._cvode is not None:
            # Restart the integrator here too, so the run after a snapshot and the one
            # after restoring it start from the same solver history: bit-identical.
            self._cvode.reset(self._t)
        return state

    def set_state(self, state) -> None:
        fmu_state, t, next_event, n_events = state
        self._restore_fmu_state(fmu_state)
        self._t, self._next_event = t, next_event
        del self.event_times[n_events:]
        if self._cvode is not None:
            self._call("setTime", self._live().setTime, t)
            self._cvode.reset(t)

    def close(self) -> None:
        self._cvode = None  # its callbacks call the FMU: drop it first
        super().close()

    def _release(self) -> None:
        self._cvode = None
        super()._release()
