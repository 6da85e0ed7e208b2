"""FMU blocks: any FMI 2.0 or 3.0 co-simulation FMU as a :class:`Block`, through fmpy.

The block's ports come from the modelDescription (one port per numeric input
and output variable, an FMI 3 array as one port of its flattened size), or from
a mapping of our port names to lists of the FMU's variables or elements
(``{"thrusts": ["T1", "T2", "T3", "T4"]}``, ``{"first": ["u[1]"]}``). How each
FMI type appears is described in :mod:`components.fmi.variables`; every value
is converted and checked by its variable's type, and parameter errors are
raised when the block is built.

Direct feedthrough is read from the modelDescription (output dependencies):
when an output depends on a mapped input the block declares ``feedthrough``
and sets its inputs before reading its outputs.

The instance's lifecycle (the chokepoint of every FMI call, logging,
termination, rollback) is :mod:`components.fmi.instance`; the ports and their
transfer are :mod:`components.fmi.ports`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Discard, fmi2LastSuccessfulTime, fmi2Terminated
from hycosim.automaton.block import Block
from hycosim.automaton.exceptions import FMUError

from .events import FMUEvents
from .instance import _KEYS, FMUInstance, _reraise, read_description
from .intermediate import FMUIntermediate
from .ports import FMUPorts
from .variables import is_signal

__all__ = ["FMUBlock", "read_description"]


class _FMUBase(FMUEvents, FMUPorts, FMUInstance, Block):
    """What co-simulation and model-exchange blocks share: variables, ports and
    their transfer, parameters, instance lifecycle, logging and rollback."""

    _interface = "cs"

    def __init__(self, name: str, path: str | Path, *,
                 inputs: Mapping[str, str | Sequence[str]] | None = None,
                 outputs: Mapping[str, str | Sequence[str]] | None = None,
                 parameters: Mapping[str, Any] | None = None, logging: bool = False,
                 group_arrays: bool = False, event_mode: bool | None = False,
                 early_return: bool | None = None):
        self.path = Path(path)
        md = read_description(self.path, self._interface)
        self.md = md
        self.fmi = {"1.0": 1, "2.0": 2}.get(md.fmiVersion, 3)
        self._vars = {v.name: v for v in md.modelVariables}
        self.parameters: dict[str, Any] = {}
        given = dict(parameters or {})
        # structural parameters first: array sizes depend on them
        for k in sorted(given, key=lambda n: self._var("parameters", n).causality
                        != "structuralParameter"):
            self._set_start(k, given[k])
        ins = self._map_ports("inputs", inputs, ("input",), group_arrays)
        outs = self._map_ports("outputs", outputs, ("output",), group_arrays)
        # clocked variables and Clocks (FMI 3 with Event Mode) are ports of their own
        ins, outs, ev_in, ev_out = self._event_ports(ins, outs, event_mode, early_return)
        ft = self._feedthrough({**ins, **ev_in}, {**outs, **ev_out})
        #: whether a mapped output depends on a mapped input in initialisation mode
        #: (the initial unknowns and their dependencies): the master's initial order
        self.initial_feedthrough = self._initial_feedthrough(ins, outs)
        #: FMI 2 and 3 initialise in two phases (the master sets the connected inputs
        #: between them); FMI 1.0's fmiInitializeSlave is one call
        self.two_phase = self.fmi != 1
        super().__init__(name, {p: len(es) for p, es in {**ins, **ev_in}.items()},
                         {p: len(es) for p, es in {**outs, **ev_out}.items()}, feedthrough=ft)
        #: port -> the FMU variables (``u[k]`` for an array element) it maps, per direction
        self.port_variables: dict[str, dict[str, list[str]]] = {
            d: {p: [e.var.name if e.size == 1 else f"{e.var.name}[{e.k + 1}]" for e in es]
                for p, es in m.items()} for d, m in (("inputs", {**ins, **ev_in}),
                                                     ("outputs", {**outs, **ev_out}))}
        self._split_plans(ins, outs)
        for port, dtype, _ in self._out_plan:
            self.y[port] = np.zeros(self.outputs[port], dtype=dtype)
        for port, var in self._text_out:
            self.y[port] = np.array(["" if var.type == "String" else b""], dtype=object)
        for port, var in self._text_in:
            start = self.parameters.get(var.name, var.start)
            if var.type == "Binary" and isinstance(start, str):
                start = bytes.fromhex(start)
            self.u[port] = np.array([start if start is not None else
                                     "" if var.type == "String" else b""], dtype=object)
        # inputs start at their start values (or the given ones) and may stay unconnected
        for port, dtype, segs in self._plan({p: es for p, es in ins.items()
                                             if p not in dict(self._text_in)},
                                            is_input=True)[1]:
            self.u[port] = u = np.zeros(self.inputs[port], dtype=dtype)
            for g, gpos, ppos, _ in segs:
                u[ppos] = g.np[gpos]
        self._init_event_ports()
        # an unconnected clock input never ticks
        self.optional_inputs = frozenset(
            p for p, es in {**ins, **ev_in}.items()
            if all(e.var.start is not None or e.var.name in self.parameters
                   or e.var.type == "Clock" for e in es))
        #: inputs and outputs that are not ports (clocks and clocked variables without
        #: Event Mode, time-based input clocks, String/Binary arrays)
        self.non_signals = sorted(v.name for v in md.modelVariables
                                  if v.causality in ("input", "output")
                                  and (not is_signal(v) or getattr(v, "clocks", None))
                                  and v.name not in ins and v.name not in outs
                                  and v.name not in ev_in and v.name not in ev_out)
        self.logging = logging
        self.log: list[str] = []
        self._fmu = None
        self._unzipped: str | None = None
        self._condition = "not initialised"
        self._key = next(_KEYS)
        caps = self._caps()
        self.can_rollback = bool(getattr(caps, "canGetAndSetFMUstate", False)
                                 or getattr(caps, "canGetAndSetFMUState", False))
        self.can_serialize = bool(getattr(caps, "canSerializeFMUstate", False)
                                  or getattr(caps, "canSerializeFMUState", False))


class FMUBlock(FMUIntermediate, _FMUBase):
    """A co-simulation FMU in a diagram.

    Parameters
    ----------
    name : str
    path : str or Path
        The ``.fmu`` file.
    inputs, outputs : mapping of port -> variable name or list of names, optional
        Default: one port per numeric input / output variable, named as it,
        whatever the name (``"sensor.y[1]"``, ``"der(body.x)"``, ``"'a b'"``;
        connect it as ``"block.sensor.y[1]"``: the block is the part before the
        first dot); an FMI 3 array is one port of its size. ``"u[k]"`` maps
        element k (1-based) of an array. ``inputs`` may also map tunable
        parameters, which are then set before every step. An input port whose
        variables have start values starts at them (or at the ``parameters``
        given) and may stay unconnected.
    parameters : mapping of variable name -> value, optional
        Start values (parameters, structural parameters, inputs, variables with
        an exact start), checked against the variable's type when the block is
        built; structural parameters of FMI 3 are set in configuration mode.
    logging : bool
        Ask the FMU for debug logging (errors are always captured).
    group_arrays : bool
        With the default ports: scalar variables named ``a[1]`` .. ``a[n]``
        (Modelica's array elements) become one port ``a`` of size n.
    event_mode : bool, optional
        FMI 3.0 co-simulation with Event Mode (``eventModeUsed``): the FMU's events
        go through Event Mode, its Clocks and clocked variables are ports (see
        :mod:`components.fmi.events`). Default: when the modelDescription declares
        ``hasEventMode``. Under a Master with ``event_location=True`` the master ends
        the macro step at the FMU's events; otherwise the block handles them inside
        its step.
    early_return : bool, optional
        ``earlyReturnAllowed`` (default: with Event Mode): ``doStep`` may stop at an
        event before the end of the step.
    intermediate_update : bool, optional
        Give the FMU the ``fmi3IntermediateUpdateCallback`` (see
        :mod:`components.fmi.intermediate`). Default: when the modelDescription
        declares ``providesIntermediateUpdate``; otherwise the FMU gets none. With
        early return the master may ask the FMU there to end its step at another
        block's event.
    on_intermediate : callable, optional
        ``hook(t, values)`` called at each intermediate update, ``values`` the output
        variables declared ``intermediateUpdate`` at ``t`` by name (empty where the FMU
        allows no get); needs the callback.
    """

    def __init__(self, name: str, path: str | Path, *,
                 inputs: Mapping[str, str | Sequence[str]] | None = None,
                 outputs: Mapping[str, str | Sequence[str]] | None = None,
                 parameters: Mapping[str, Any] | None = None, logging: bool = False,
                 group_arrays: bool = False, event_mode: bool | None = None,
                 early_return: bool | None = None, intermediate_update: bool | None = None,
                 on_intermediate=None):
        super().__init__(name, path, inputs=inputs, outputs=outputs, parameters=parameters,
                         logging=logging, group_arrays=group_arrays, event_mode=event_mode,
                         early_return=early_return)
        self._intermediate_setup(intermediate_update, on_intermediate)

    def initialize(self, t0: float) -> None:
        self.enter_initialization(t0)
        self._exit_initialization()  # the inputs at their start values

    def enter_initialization(self, t0: float) -> None:
        """Instantiate, set the start values and parameters, enter initialisation mode
        (FMI 1.0: initialise the slave, which has no such mode)."""
        fmu = self._instantiate(t0)
        # fmi2DoStep without fmpy's checking wrapper (the status is checked in do_step)
        # a ctypes function of the FMU's library (typed Any: ctypes' are not), or None
        self._do_step_raw: Any = getattr(fmu, "_functions", {}).get("fmi2DoStep") or \
            fmu.fmi2DoStep if self.fmi == 2 else None
        if self.fmi == 1:
            self._call("fmiInitializeSlave", fmu.initialize, t0)
        self._t0 = t0
        if self.event_mode:
            self._events_reset(t0)

    def initial_output(self, t: float) -> None:
        """The outputs in initialisation mode, from the inputs set now."""
        self._push_inputs()
        self._pull_outputs()

    def exit_initialization(self) -> None:
        """Leave initialisation mode with the inputs the master set."""
        if self.fmi != 1:
            self._push_inputs()
        self._exit_initialization()

    def _exit_initialization(self) -> None:
        fmu = self._live()
        if self.event_mode:
            self._clock_timing()
        if self.fmi != 1:
            self._call(f"fmi{self.fmi}ExitInitializationMode", fmu.exitInitializationMode)
        if self.event_mode:
            self._events_after_init(self._t0)
        self._condition = "running"

    def output(self, t: float) -> None:
        if self.feedthrough:
            self._push_inputs()
        self._pull_outputs()
        if self.event_mode:  # clock tick counts and clocked outputs, held between ticks
            self.y.update(self._ev_y)

    def do_step(self, t: float, h: float) -> None:
        self._push_inputs()
        fmu = self._fmu
        if self.fmi == 1:
            from fmpy.fmi1 import fmi1Discard, fmi1LastSuccessfulTime

            try:
                fmu.fmi1DoStep(fmu.component, t, h, 1)
            except FMICallException as exc:
                if exc.status != fmi1Discard:
                    self._call("fmiDoStep", _reraise, exc)
                # FMI 1.0 has no terminate flag: a Discard is the slave stopping early
                t_end = self._call("fmiGetRealStatus", fmu.getRealStatus,
                                   fmi1LastSuccessfulTime).value
                self._terminated(t_end)
        elif self.fmi == 2:
            try:
                status = self._do_step_raw(fmu.component, t, h, 1)
            except FMICallException as exc:
                status = exc.status
            if status > 1:
                self._step_refused(t, h, status)
        elif self.event_mode:
            self._event_do_step(t, h)
        else:
            _, terminate, early, t_last = self._call("fmi3DoStep", fmu.doStep, t, h, True)
            self._intermediate_done(t_last)
            if terminate:
                self._terminated(t_last)
            if early and t_last < t + h - 1e-12 * max(1.0, abs(t)):
                self._fail("fmi3DoStep returned early")
                raise FMUError(f"FMU block {self.name!r} ({self.path.name}): doStep from "
                               f"t = {t:.9g} s returned early at {t_last:.9g} s, which this "
                               f"block does not allow (earlyReturnAllowed is false)",
                               function="fmi3DoStep", status="OK", log=self.log)

    def _step_refused(self, t: float, h: float, status: int) -> None:
        """fmi2DoStep from ``t`` by ``h`` returned ``status`` (Discard, Error, Fatal):
        the FMU asked to terminate (SimulationTerminated), or an FMUError. Also called by
        the compiled loop (:mod:`components.fmi.loop`) for the step it made."""
        fmu = self._fmu
        if status != fmi2Discard:
            self._call("fmi2DoStep", _reraise, FMICallException("fmi2DoStep", status))
        terminated = self._call("fmi2GetBooleanStatus", fmu.getBooleanStatus, fmi2Terminated)
        if not terminated:
            self._fail("fmi2DoStep returned Discard")
            raise FMUError(f"FMU block {self.name!r} ({self.path.name}): the step from "
                           f"t = {t:.9g} s by {h:.9g} s was discarded and the FMU did not ask "
                           f"to terminate", function="fmi2DoStep", status="Discard",
                           log=self.log) from None
        t_end = self._call("fmi2GetRealStatus", fmu.getRealStatus, fmi2LastSuccessfulTime)
        self._terminated(t_end)

    def get_state(self):
        if self.event_mode:
            return self._fmu_state(), self._events_state()
        return self._fmu_state()

    def set_state(self, state) -> None:
        if self.event_mode:
            if not (isinstance(state, tuple) and len(state) == 2):
                raise FMUError(f"FMU block {self.name!r}: set_state needs a state from "
                               f"get_state(); got {type(state).__name__}.")
            self._restore_fmu_state(state[0])
            self._restore_events(state[1])
            return
        self._restore_fmu_state(state)


# the compiled master loop for diagrams of these blocks (registered with the master)
from . import loop as _loop  # noqa: E402, F401
