"""FMU blocks: any FMI 2.0 or 3.0 co-simulation FMU as a :class:`Block`, through fmpy.

The block's ports come from the modelDescription (one port per numeric input
and output variable, an FMI 3 array as one port of its flattened size), or from
a mapping of our port names to lists of the FMU's variables or elements
(``{"thrusts": ["T1", "T2", "T3", "T4"]}``, ``{"first": ["u[1]"]}``). How each
FMI type appears is described in :mod:`components.fmi.variables`; every value
is converted and checked by its variable's type, and parameter errors are
raised when the block is built.

Every call into the FMU goes through one chokepoint that turns a bad status
into an :class:`~automaton.exceptions.FMUError` carrying the FMI function, its
status and the messages *this* instance logged (each instance has its own
logger); the instance is freed on close and on error, and any later call
raises a clear FMUError instead of touching freed memory.

Direct feedthrough is read from the modelDescription (output dependencies):
when an output depends on a mapped input the block declares ``feedthrough``
and sets its inputs before reading its outputs.

Termination: an FMU that asks to stop (FMI 2 ``fmi2Discard`` with
``fmi2Terminated``; FMI 3 ``terminateSimulation``) raises
:class:`~automaton.exceptions.SimulationTerminated` with the FMU's time and
reason; the master ends the run there and keeps the trace.

Rollback: ``get_state`` serialises the FMU state to bytes and frees the FMU's
copy at once, so a discarded snapshot holds no FMU memory; ``set_state``
deserialises it.
"""

from __future__ import annotations

import ctypes
import itertools
import re
import shutil
import weakref
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from fmpy.fmi1 import FMICallException

from automaton.block import Block
from automaton.exceptions import (
    FMUError,
    ParameterError,
    SimulationTerminated,
    did_you_mean,
)

from .variables import is_signal, Element, Group, convert_value, enum_values, type_info

__all__ = ["FMUBlock", "read_description"]

_STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]
_ELEMENT = re.compile(r"^(.*)\[(\d+)\]$")


def read_description(path: str | Path, interface: str = "cs"):
    """Check that ``path`` is an FMI 2.0/3.0 FMU with the ``interface`` ('cs' for
    co-simulation, 'me' for model exchange); return fmpy's ModelDescription."""
    from fmpy import read_model_description

    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"`path`: the FMU {str(path)!r} does not exist.")
    if not zipfile.is_zipfile(path):
        raise FMUError(f"{str(path)!r} is not an FMU: it is not a zip archive.")
    with zipfile.ZipFile(path) as z:
        if "modelDescription.xml" not in z.namelist():
            raise FMUError(f"{str(path)!r} is not an FMU: it has no modelDescription.xml.")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:
        raise FMUError(f"{str(path)!r}: the modelDescription cannot be read: {exc}") from None
    if md.fmiVersion not in ("2.0", "3.0"):
        raise FMUError(f"{str(path)!r} is an FMI {md.fmiVersion} FMU; FMI 2.0 and 3.0 are "
                       f"supported.")
    have = [k for k, a in (("co-simulation", md.coSimulation), ("model exchange",
                                                                md.modelExchange),
                           ("scheduled execution", getattr(md, "scheduledExecution", None)))
            if a is not None]
    want = md.coSimulation if interface == "cs" else md.modelExchange
    if want is None:
        what = "co-simulation" if interface == "cs" else "model exchange"
        use = {"cs": " (use FMUModelExchangeBlock)" if md.modelExchange is not None else "",
               "me": " (use FMUBlock)" if md.coSimulation is not None else ""}[interface]
        raise FMUError(f"{str(path)!r} does not provide {what}; it provides "
                       f"{' and '.join(have) or 'no interface'}{use}.")
    return md


# FMI 2 loggers: fmpy's native proxy formats the variadic message and calls one
# Python function for every instance, so the instance is found by the
# componentEnvironment pointer each block registers here.
_FMI2_LOGS: weakref.WeakValueDictionary[int, _FMUBase] = weakref.WeakValueDictionary()
_KEYS = itertools.count(1)
_FMI2_LOGGER = None


def _fmi2_logger(env, instance, status, category, message):
    block = _FMI2_LOGS.get(env or 0)
    if block is not None:
        block._log(status, message)


class _FMUBase(Block):
    """What co-simulation and model-exchange blocks share: variables, ports and
    their transfer, parameters, instance lifecycle, logging and rollback."""

    _interface = "cs"

    def __init__(self, name: str, path: str | Path, *,
                 inputs: Mapping[str, str | Sequence[str]] | None = None,
                 outputs: Mapping[str, str | Sequence[str]] | None = None,
                 parameters: Mapping[str, Any] | None = None, logging: bool = False):
        self.path = Path(path)
        md = read_description(self.path, self._interface)
        self.md = md
        self.fmi = 3 if md.fmiVersion == "3.0" else 2
        self._vars = {v.name: v for v in md.modelVariables}
        self.parameters: dict[str, Any] = {}
        given = dict(parameters or {})
        # structural parameters first: array sizes depend on them
        for k in sorted(given, key=lambda n: self._var("parameters", n).causality
                        != "structuralParameter"):
            self._set_start(k, given[k])
        ins = self._map_ports("inputs", inputs, ("input",))
        outs = self._map_ports("outputs", outputs, ("output",))
        ft = self._feedthrough(ins, outs)
        super().__init__(name, {p: len(es) for p, es in ins.items()},
                         {p: len(es) for p, es in outs.items()}, feedthrough=ft)
        #: port -> the FMU variables (``u[k]`` for an array element) it maps, per direction
        self.port_variables: dict[str, dict[str, list[str]]] = {
            d: {p: [e.var.name if e.size == 1 else f"{e.var.name}[{e.k + 1}]" for e in es]
                for p, es in m.items()} for d, m in (("inputs", ins), ("outputs", outs))}
        self._in_groups, self._in_plan = self._plan(ins, is_input=True)
        self._out_groups, self._out_plan = self._plan(outs, is_input=False)
        for port, dtype, _ in self._out_plan:
            self.y[port] = np.zeros(self.outputs[port], dtype=dtype)
        self.non_signals = sorted(v.name for v in md.modelVariables
                                  if not is_signal(v) and v.causality in ("input", "output"))
        self.logging = logging
        self.log: list[str] = []
        self._fmu = None
        self._unzipped: str | None = None
        self._condition = "not initialised"
        self._key = next(_KEYS)
        caps = md.coSimulation if self._interface == "cs" else md.modelExchange
        self.can_rollback = bool(getattr(caps, "canGetAndSetFMUstate", False)
                                 or getattr(caps, "canGetAndSetFMUState", False))
        self.can_serialize = bool(getattr(caps, "canSerializeFMUstate", False)
                                  or getattr(caps, "canSerializeFMUState", False))

    # -- variables and ports ------------------------------------------------------------------
    def _var(self, param: str, name: str):
        if name not in self._vars:
            raise ParameterError(f"`{param}`: the FMU {self.path.name!r} has no variable "
                                 f"{name!r}{did_you_mean(name, self._vars)}.")
        return self._vars[name]

    def size_of(self, var) -> int:
        """Number of elements of ``var`` (structural parameters resolved)."""
        n = 1
        for d in getattr(var, "dimensions", None) or ():
            if d.start is not None:
                n *= int(d.start)
            else:
                dv = d.variable
                n *= int(self.parameters[dv.name][0]) if dv.name in self.parameters \
                    else int(dv.start)
        return n

    def _set_start(self, name: str, value) -> None:
        var = self._var("parameters", name)
        if var.causality not in ("parameter", "structuralParameter", "input") and \
                getattr(var, "initial", None) != "exact":
            raise ParameterError(f"`parameters`: {name!r} is {_a(var.causality)} "
                                 f"{var.causality} of the FMU without an exact start value; "
                                 f"only parameters, inputs and variables with initial='exact' "
                                 f"can be set.")
        if var.variability == "constant":
            raise ParameterError(f"`parameters`: {name!r} is a constant of the FMU.")
        self.parameters[name] = convert_value("parameters", var, self.fmi, value,
                                              self.size_of(var))

    def _elements(self, param: str, name: str, causalities) -> list[Element]:
        m = _ELEMENT.match(name)
        base, k = (m.group(1), int(m.group(2))) if m and m.group(1) in self._vars else (name, 0)
        var = self._var(param, base)
        ok = var.causality in causalities or (
            param == "inputs" and var.causality == "parameter" and var.variability == "tunable")
        if not ok:
            extra = " or a tunable parameter" if param == "inputs" else ""
            raise ParameterError(f"`{param}`: {base!r} is {_a(var.causality)} "
                                 f"{var.causality} ({var.variability}) of the FMU, not an "
                                 f"{causalities[0]}{extra}.")
        if not is_signal(var):
            raise ParameterError(f"`{param}`: {base!r} is a {var.type} variable; {var.type} "
                                 f"variables are not signals: use set_value()/get_value() "
                                 f"or `parameters`.")
        n = self.size_of(var)
        if not k:
            return [Element(var, i, n) for i in range(n)]
        if not 1 <= k <= n:
            raise ParameterError(f"`{param}`: element {name!r} is out of range; {base!r} has "
                                 f"{n} element(s), addressed {base}[1] .. {base}[{n}].")
        return [Element(var, k - 1, n)]

    def _map_ports(self, param, mapping, causalities) -> dict[str, list[Element]]:
        if mapping is None:
            return {v.name: self._elements(param, v.name, causalities)
                    for v in self._vars.values() if v.causality in causalities and is_signal(v)}
        out = {}
        for port, names in mapping.items():
            names = [names] if isinstance(names, str) else list(names)
            out[port] = [e for n in names for e in self._elements(param, n, causalities)]
            if not out[port]:
                raise ParameterError(f"`{param}`: port {port!r} maps no variable.")
        return out

    def _feedthrough(self, ins, outs) -> bool:
        """True when a mapped output depends on a mapped input (ModelStructure), or
        when a tunable parameter is mapped as an input (dependencies never list
        parameters, yet an output may change with one)."""
        in_vars = {e.var.name for es in ins.values() for e in es}
        if not in_vars:
            return False
        if any(self._vars[n].causality == "parameter" for n in in_vars):
            return True
        out_vars = {e.var.name for es in outs.values() for e in es}
        for u in self.md.outputs:
            if u.variable.name not in out_vars:
                continue
            if u.dependencies is None:  # no dependency list: depends on everything
                return True
            if in_vars & {d.name for d in u.dependencies}:
                return True
        return False

    def _plan(self, ports: dict[str, list[Element]], is_input: bool):
        """Transfer groups (one per Get/Set function) and, per port, its dtype and
        ``(group, positions in the group buffer, positions in the port)`` segments."""
        by_fn: dict[str, dict[str, tuple[Any, int]]] = {}
        for es in ports.values():
            for e in es:
                by_fn.setdefault(type_info(e.var.type, self.fmi).fn, {})[e.var.name] = (e.var,
                                                                                        e.size)
        groups = {fn: Group(type_info(next(iter(vs.values()))[0].type, self.fmi),
                            list(vs.values())) for fn, vs in by_fn.items()}
        for g in groups.values():
            if is_input:  # unmapped array elements keep their start values
                for v in g.vars:
                    n = self.size_of(v)
                    if v.name in self.parameters:
                        vals = self.parameters[v.name]
                    elif v.start is not None:
                        vals = [_parse(v.type, s) for s in str(v.start).split()]
                        vals = (vals * n)[:n] if len(vals) < n else vals[:n]
                    else:
                        continue
                    g.np[g.offset[v.name]:g.offset[v.name] + n] = vals
        plan = []
        for port, es in ports.items():
            types = {e.var.type for e in es}
            dtype = {"Int64": np.int64, "UInt64": np.uint64}.get(types.pop(), float) \
                if len(types) == 1 else float
            segs = []
            for fn, g in groups.items():
                ix = [(g.offset[e.var.name] + e.k, j) for j, e in enumerate(es)
                      if type_info(e.var.type, self.fmi).fn == fn]
                if not ix:
                    continue
                gpos = np.array([a for a, _ in ix])
                ppos = np.array([b for _, b in ix])
                checks = None
                if is_input:
                    checks = _checks([es[j] for j in ppos], self.fmi)
                segs.append((g, _as_slice(gpos), _as_slice(ppos), checks))
            plan.append((port, dtype, segs))
        return list(groups.values()), plan

    # -- the chokepoint -----------------------------------------------------------------------
    def _live(self):
        """The instance, or a clear FMUError when it is closed, failed or not started."""
        fmu = self._fmu
        if fmu is None:
            raise FMUError(f"FMU block {self.name!r} ({self.path.name}) is {self._condition}; "
                           f"call initialize() to start a new instance.", log=self.log)
        return fmu

    def _call(self, function: str, fn, *args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except FMICallException as exc:
            status = _STATUS[exc.status] if 0 <= exc.status < len(_STATUS) else str(exc.status)
            self._fail(f"{exc.function} returned {status}")
            raise FMUError(f"FMU block {self.name!r} ({self.path.name})", function=exc.function,
                           status=status, log=self.log) from None
        except FMUError:
            raise
        except Exception as exc:
            self._fail(f"{function} failed")
            raise FMUError(f"FMU block {self.name!r} ({self.path.name}): {function} failed: "
                           f"{exc}", function=function, status="Error", log=self.log) from None

    def _fail(self, why: str) -> None:
        self._release()
        self._condition = f"unusable after an earlier error ({why})"

    def _log(self, status: int, message) -> None:
        text = message.decode(errors="replace") if isinstance(message, bytes) else str(message
                                                                                       or "")
        self.log.append(f"[{_STATUS[status] if 0 <= status < 6 else status}] {text}")

    def _logger3(self, env, status, category, message):
        self._log(status, message)

    # -- instance lifecycle -------------------------------------------------------------------
    def _instantiate(self, t0: float):
        """Load, instantiate, configure (FMI 3 structural parameters), enter
        initialisation and set the start values; returns the fmpy FMU."""
        from fmpy import extract

        global _FMI2_LOGGER
        self._release()
        self.log = []
        self._condition = "being initialised"
        self._unzipped = extract(str(self.path))
        caps = self.md.coSimulation if self._interface == "cs" else self.md.modelExchange
        kw = dict(guid=self.md.guid, unzipDirectory=self._unzipped,
                  modelIdentifier=caps.modelIdentifier, instanceName=self.name)
        if self.fmi == 2:
            from fmpy import fmi2

            cls = fmi2.FMU2Slave if self._interface == "cs" else fmi2.FMU2Model
            self._fmu = fmu = self._call("load", cls, **kw)
            if _FMI2_LOGGER is None:
                _FMI2_LOGGER = fmi2.fmi2CallbackLoggerTYPE(_fmi2_logger)
            cb = fmi2.fmi2CallbackFunctions()
            cb.logger = _FMI2_LOGGER
            cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmi2.calloc)
            cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmi2.free)
            cb.componentEnvironment = ctypes.c_void_p(self._key)
            _FMI2_LOGS[self._key] = self
            try:
                from fmpy.logging import addLoggerProxy
                addLoggerProxy(ctypes.byref(cb))
            except Exception:  # noqa: BLE001 - without the proxy we still get the raw format
                pass
            self._callbacks = cb
            self._call("fmi2Instantiate", fmu.instantiate, False, cb, self.logging)
            self._call("fmi2SetupExperiment", fmu.setupExperiment, None, t0)
            self._call("fmi2EnterInitializationMode", fmu.enterInitializationMode)
            self._set_values(self.parameters)
        else:
            from fmpy import fmi3

            if self._interface == "cs":
                self._fmu = fmu = self._call("load", fmi3.FMU3Slave, **kw)
                self._call("fmi3InstantiateCoSimulation", fmu.instantiate, False, self.logging,
                           False, False, self._logger3)
            else:
                self._fmu = fmu = self._call("load", fmi3.FMU3Model, **kw)
                self._call("fmi3InstantiateModelExchange", fmu.instantiate, False,
                           self.logging, self._logger3)
            structural = {k: v for k, v in self.parameters.items()
                          if self._vars[k].causality == "structuralParameter"}
            if structural:
                self._call("fmi3EnterConfigurationMode", fmu.enterConfigurationMode)
                self._set_values(structural)
                self._call("fmi3ExitConfigurationMode", fmu.exitConfigurationMode)
            self._call("fmi3EnterInitializationMode", fmu.enterInitializationMode, None, t0)
            self._set_values({k: v for k, v in self.parameters.items() if k not in structural})
        self._condition = "initialising"
        return fmu

    def _set_values(self, values: Mapping[str, Any]) -> None:
        """Set converted values (see convert_value) grouped by Set function."""
        fmu = self._live()
        by_fn: dict[str, list] = {}
        for name, val in values.items():
            by_fn.setdefault(type_info(self._vars[name].type, self.fmi).fn, []).append(
                (self._vars[name], val))
        for fn, items in by_fn.items():
            vrs = [v.valueReference for v, _ in items]
            if fn == "String":
                self._call(f"fmi{self.fmi}SetString", fmu.setString, vrs,
                           [x for _, x in items])
            elif fn == "Binary":
                self._call("fmi3SetBinary", fmu.setBinary, vrs, [x for _, x in items])
            else:
                flat = [x for _, xs in items for x in xs]
                info = type_info(items[0][0].type, self.fmi)
                vr = (ctypes.c_uint32 * len(vrs))(*vrs)
                buf = (info.ctype * len(flat))(*flat)
                setter = getattr(fmu, f"fmi{self.fmi}Set{fn}")
                args = (fmu.component, vr, len(vrs), buf) + ((len(flat),) if self.fmi == 3
                                                            else ())
                self._call(f"fmi{self.fmi}Set{fn}", setter, *args)

    def set_value(self, name: str, value) -> None:
        """Set a variable now (a tunable parameter or input between steps, any
        type including String and Binary), converted and checked by its type."""
        self._live()
        var = self._var("name", name)
        if not (var.causality == "input" or (var.causality == "parameter"
                                             and var.variability == "tunable")):
            raise ParameterError(f"`name`: {name!r} is a {var.variability} {var.causality}; "
                                 f"only inputs and tunable parameters can be set during a run.")
        self._set_values({name: convert_value("value", var, self.fmi, value,
                                              self.size_of(var))})

    def get_value(self, name: str):
        """The current value of a variable: a float/int/bool list for numeric
        types (one element per array element), a str or bytes."""
        fmu = self._live()
        var = self._var("name", name)
        vr = [var.valueReference]
        if var.type == "String":
            text = self._call(f"fmi{self.fmi}GetString", fmu.getString, vr)[0]
            return text.decode() if isinstance(text, bytes) else text
        if var.type == "Binary":
            return bytes(self._call("fmi3GetBinary", fmu.getBinary, vr)[0])
        info = type_info(var.type, self.fmi)
        n = self.size_of(var)
        buf = (info.ctype * n)()
        getter = getattr(fmu, f"fmi{self.fmi}Get{info.fn}")
        args = (fmu.component, (ctypes.c_uint32 * 1)(*vr), 1, buf) + ((n,) if self.fmi == 3
                                                                     else ())
        self._call(f"fmi{self.fmi}Get{info.fn}", getter, *args)
        return [bool(x) for x in buf] if var.type == "Boolean" else list(buf)

    # -- port transfer ------------------------------------------------------------------------
    def _push_inputs(self) -> None:
        fmu = self._live()
        u = self.u
        for port, _, segs in self._in_plan:
            val = u[port]
            for g, gpos, ppos, checks in segs:
                x = val[ppos]
                if checks is not None:
                    _check_input(self.name, port, x, checks, ppos)
                g.np[gpos] = x
        for g in self._in_groups:
            if g.n:
                self._group_call(fmu, "Set", g)

    def _group_call(self, fmu, verb: str, g) -> None:
        """``fmi{2,3}{Get,Set}<Type>`` of one variable group (FMI 3 also passes the
        number of values, arrays included)."""
        fn = f"fmi{self.fmi}{verb}{g.info.fn}"
        args = (fmu.component, g.vr, len(g.vars), g.buf) + ((g.n,) if self.fmi == 3 else ())
        self._call(fn, getattr(fmu, fn), *args)

    def _pull_outputs(self) -> None:
        fmu = self._live()
        for g in self._out_groups:
            if g.n:
                self._group_call(fmu, "Get", g)
        y = self.y
        for port, dtype, segs in self._out_plan:
            out = np.empty(self.outputs[port], dtype=dtype)
            for g, gpos, ppos, _ in segs:
                out[ppos] = g.np[gpos]
            y[port] = out

    # -- rollback -----------------------------------------------------------------------------
    @property
    def supports_rollback(self) -> bool:
        return self.can_rollback

    def _state_fns(self):
        f = self._fmu
        if self.fmi == 2:
            return (f.getFMUstate, f.setFMUstate, f.freeFMUstate, f.serializeFMUstate,
                    f.deSerializeFMUstate)
        return (f.getFMUState, f.setFMUState, f.freeFMUState, f.serializeFMUState,
                f.deserializeFMUState)

    def _fmu_state(self):
        """The FMU state as bytes (serialised; the FMU's own copy freed at once) or,
        for an FMU that cannot serialise, a handle that frees it when discarded."""
        if not self.can_rollback:
            raise NotImplementedError(f"the FMU {self.path.name!r} cannot get and set its "
                                      f"state (canGetAndSetFMUstate is false).")
        self._live()
        get, _, free, ser, _ = self._state_fns()
        if not self.can_serialize:
            return _StateHandle(self, self._call("getFMUState", get))

        def snapshot():
            st = get()
            try:
                return ser(st)
            finally:
                free(st)
        return self._call("getFMUState/serializeFMUState", snapshot)

    def _restore_fmu_state(self, state) -> None:
        self._live()
        _, setst, free, _, deser = self._state_fns()
        if isinstance(state, _StateHandle):
            if state.owner() is not self or state.generation != self._key:
                raise FMUError(f"FMU block {self.name!r}: the state was taken from another "
                               f"instance.")
            self._call("setFMUState", setst, state.state)
            return
        if not isinstance(state, bytes):
            raise FMUError(f"FMU block {self.name!r}: set_state needs a state from "
                           f"get_state(); got {type(state).__name__}.")

        def restore():
            st = deser(state)
            try:
                setst(st)
            finally:
                free(st)
        self._call("deserializeFMUState/setFMUState", restore)

    def _terminated(self, t_end: float) -> None:
        """The FMU asked to stop at ``t_end``: free it and tell the master."""
        reason = next((m for m in reversed(self.log) if "terminat" in m.lower()), "")
        self.close()
        self._condition = f"terminated at t = {t_end:.9g} s (the FMU asked to stop)"
        raise SimulationTerminated(f"the FMU {self.path.name!r} of block {self.name!r} asked "
                                   f"to terminate at t = {t_end:.9g} s"
                                   + (f": {reason}" if reason else ""), t=t_end,
                                   block=self.name, reason=reason or "the FMU asked to stop")

    # -- closing ------------------------------------------------------------------------------
    def close(self) -> None:
        if self._fmu is not None:
            try:
                self._fmu.terminate()
            except Exception:  # noqa: BLE001 - closing after an error must still free
                pass
            self._release()
            self._condition = "closed"

    def _release(self) -> None:
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            self._key = next(_KEYS)  # states taken from the old instance become invalid
            try:
                fmu.freeInstance()
            except Exception:  # noqa: BLE001 - already broken; freeing is best effort
                pass
        if self._unzipped:
            shutil.rmtree(self._unzipped, ignore_errors=True)
            self._unzipped = None

    def __del__(self):
        try:
            self._release()
        except Exception:  # noqa: BLE001
            pass


class _StateHandle:
    """An FMU state of an FMU that cannot serialise; freed when garbage collected,
    unless its instance is gone (the instance frees its states with itself)."""

    def __init__(self, block: _FMUBase, state):
        self.owner = weakref.ref(block)
        self.generation = block._key
        self.state = state

    def __del__(self):
        b = self.owner()
        if b is not None and b._fmu is not None and b._key == self.generation:
            try:
                b._state_fns()[2](self.state)
            except Exception:  # noqa: BLE001
                pass


class FMUBlock(_FMUBase):
    """A co-simulation FMU in a diagram.

    Parameters
    ----------
    name : str
    path : str or Path
        The ``.fmu`` file.
    inputs, outputs : mapping of port -> variable name or list of names, optional
        Default: one port per numeric input / output variable, named as it (an
        FMI 3 array: one port of its size). ``"u[k]"`` maps element k (1-based)
        of an array. ``inputs`` may also map tunable parameters, which are then
        set before every step.
    parameters : mapping of variable name -> value, optional
        Start values (parameters, structural parameters, inputs, variables with
        an exact start), checked against the variable's type when the block is
        built; structural parameters of FMI 3 are set in configuration mode.
    logging : bool
        Ask the FMU for debug logging (errors are always captured).
    """

    def initialize(self, t0: float) -> None:
        fmu = self._instantiate(t0)
        self._call(f"fmi{self.fmi}ExitInitializationMode", fmu.exitInitializationMode)
        self._condition = "running"
        self._t0 = t0

    def output(self, t: float) -> None:
        self._live()
        if self.feedthrough:
            self._push_inputs()
        self._pull_outputs()

    def do_step(self, t: float, h: float) -> None:
        fmu = self._live()
        self._push_inputs()
        if self.fmi == 2:
            from fmpy.fmi2 import fmi2Discard, fmi2LastSuccessfulTime, fmi2Terminated

            try:
                fmu.fmi2DoStep(fmu.component, t, h, 1)
            except FMICallException as exc:
                if exc.status != fmi2Discard:
                    self._call("fmi2DoStep", _reraise, exc)
                terminated = self._call("fmi2GetBooleanStatus", fmu.getBooleanStatus,
                                        fmi2Terminated)
                if not terminated:
                    self._fail("fmi2DoStep returned Discard")
                    raise FMUError(f"FMU block {self.name!r} ({self.path.name}): the step "
                                   f"from t = {t:.9g} s by {h:.9g} s was discarded and the "
                                   f"FMU did not ask to terminate", function="fmi2DoStep",
                                   status="Discard", log=self.log) from None
                t_end = self._call("fmi2GetRealStatus", fmu.getRealStatus,
                                   fmi2LastSuccessfulTime)
                self._terminated(t_end)
        else:
            _, terminate, early, t_last = self._call("fmi3DoStep", fmu.doStep, t, h, True)
            if terminate:
                self._terminated(t_last)
            if early and t_last < t + h - 1e-12 * max(1.0, abs(t)):
                self._fail("fmi3DoStep returned early")
                raise FMUError(f"FMU block {self.name!r} ({self.path.name}): doStep from "
                               f"t = {t:.9g} s returned early at {t_last:.9g} s, which this "
                               f"block does not allow (earlyReturnAllowed is false)",
                               function="fmi3DoStep", status="OK", log=self.log)

    def get_state(self):
        return self._fmu_state()

    def set_state(self, state) -> None:
        self._restore_fmu_state(state)


def _a(word: str) -> str:
    return "an" if word[:1].lower() in "aeiou" else "a"


def _reraise(exc):
    raise exc


def _parse(type_name: str, s: str):
    if type_name == "Boolean":
        return s.lower() in ("true", "1")
    if type_name in ("Real", "Float64", "Float32"):
        return float(s)
    return int(s)


def _as_slice(ix: np.ndarray):
    """A slice when the positions are contiguous (fast path), else the index array."""
    if len(ix) and np.array_equal(ix, np.arange(ix[0], ix[0] + len(ix))):
        return slice(int(ix[0]), int(ix[0]) + len(ix))
    return ix


def _checks(elements: list[Element], fmi: int):
    """Vectorised input checks of one segment, or None for real-valued elements."""
    infos = [type_info(e.var.type, fmi) for e in elements]
    if not any(i.integral for i in infos):
        return None
    lo = np.array([i.lo for i in infos])
    hi = np.array([i.hi_excl for i in infos])
    enums = [(j, enum_values(e.var)) for j, e in enumerate(elements) if e.var.type ==
             "Enumeration"]
    names = [f"{e.var.name}" + (f"[{e.k + 1}]" if e.size > 1 else "") + f" ({e.var.type})"
             for e in elements]
    return lo, hi, enums, names, [i.describe() for i in infos]


def _check_input(block: str, port: str, x, checks, ppos) -> None:
    lo, hi, enums, names, desc = checks
    if x.dtype.kind in "iu":
        bad = np.zeros(len(x), dtype=bool)
        # Integer inputs are exact; compare as Python ints only when near the 64-bit ends.
        xf = x.astype(float)
        near = np.abs(xf) >= 2.0 ** 52
        bad |= ~near & ((xf < lo) | (xf >= hi))
        for j in np.nonzero(near)[0]:
            bad[j] = not (int(lo[j]) <= int(x[j]) < int(hi[j]))
    else:
        bad = ~np.isfinite(x) | (x != np.floor(x)) | (x < lo) | (x >= hi)
    for j, allowed in enums:
        bad[j] |= (not bad[j]) and int(x[j]) not in allowed
    if bad.any():
        first = int(np.nonzero(bad)[0][0])
        allowed = dict(enums).get(first)
        at = ppos.start + first if isinstance(ppos, slice) else int(ppos[first])
        raise ParameterError(f"FMU block {block!r}: input port {port!r} element {at} goes "
                             f"to {names[first]} and got {x[first].item()!r}; expected "
                             + (f"one of {sorted(allowed)}" if allowed is not None
                                else desc[first])
                             + ".")
