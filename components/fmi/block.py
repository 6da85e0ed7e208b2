"""FMU blocks: any FMI 2.0 or 3.0 co-simulation FMU as a :class:`Block`, through fmpy.

The block's ports come from the modelDescription (one port per input and
output variable), or from a mapping of our port names to lists of the FMU's
variables (``{"thrusts": ["T1", "T2", "T3", "T4"]}``). Every call into the
FMU goes through one chokepoint that turns a bad status into an
:class:`~automaton.exceptions.FMUError` carrying the FMI function, its status
and the messages the FMU logged; the instance is freed on close and on error.
Values are exchanged through preallocated ctypes buffers viewed as numpy
arrays, so a step allocates nothing.
"""

from __future__ import annotations

import ctypes
import shutil
import zipfile
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from automaton.block import Block
from automaton.exceptions import FMUError, ParameterError, did_you_mean


__all__ = ["FMUBlock", "read_description"]

_STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]


def read_description(path: str | Path):
    """Check that ``path`` is an FMI 2.0/3.0 co-simulation FMU; return fmpy's ModelDescription."""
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
    if md.coSimulation is None:
        raise FMUError(f"{str(path)!r} is a model-exchange-only FMU; FMUBlock needs "
                       f"co-simulation.")
    return md


class FMUBlock(Block):
    """A co-simulation FMU in a diagram.

    Parameters
    ----------
    name : str
    path : str or Path
        The ``.fmu`` file.
    inputs, outputs : mapping of port -> variable name or list of names, optional
        Default: one port (size 1) per input / output variable, named as it.
    parameters : mapping of variable name -> float, optional
        Start values set in initialisation mode (parameters or inputs).
    logging : bool
        Ask the FMU for debug logging (errors are always captured).
    """

    def __init__(self, name: str, path: str | Path, *,
                 inputs: Mapping[str, str | Sequence[str]] | None = None,
                 outputs: Mapping[str, str | Sequence[str]] | None = None,
                 parameters: Mapping[str, float] | None = None, logging: bool = False):
        self.path = Path(path)
        md = read_description(self.path)
        self.md = md
        self.fmi = 3 if md.fmiVersion == "3.0" else 2
        self._vars = {v.name: v for v in md.modelVariables}
        ins = self._map_ports("inputs", inputs, ("input",))
        outs = self._map_ports("outputs", outputs, ("output",))
        self.parameters = {}
        for k, v in (parameters or {}).items():
            var = self._var("parameters", k)
            if var.causality not in ("parameter", "input"):
                raise ParameterError(f"`parameters`: {k!r} is a {var.causality} of the FMU; "
                                     f"only parameters and inputs can be set.")
            self.parameters[var.valueReference] = float(v)
        super().__init__(name, {p: len(vs) for p, vs in ins.items()},
                         {p: len(vs) for p, vs in outs.items()})
        self._in_map, self._out_map = ins, outs
        n_in = sum(len(v) for v in ins.values())
        n_out = sum(len(v) for v in outs.values())
        vr_t = ctypes.c_uint32
        self._in_vr = (vr_t * n_in)(*[self._vars[v].valueReference for vs in ins.values()
                                      for v in vs])
        self._out_vr = (vr_t * n_out)(*[self._vars[v].valueReference for vs in outs.values()
                                        for v in vs])
        self._in_buf = (ctypes.c_double * n_in)()
        self._out_buf = (ctypes.c_double * n_out)()
        self._in_np = np.frombuffer(self._in_buf) if n_in else np.zeros(0)
        self._out_np = np.frombuffer(self._out_buf) if n_out else np.zeros(0)
        self._in_slices, self._out_slices = _slices(ins), _slices(outs)
        self.logging = logging
        self.log: list[str] = []
        self._fmu = None
        self._unzipped: str | None = None
        self.can_rollback = bool(getattr(md.coSimulation, "canGetAndSetFMUstate", False))

    # -- variables and ports ------------------------------------------------------------------
    def _var(self, param: str, name: str):
        if name not in self._vars:
            raise ParameterError(f"`{param}`: the FMU {self.path.name!r} has no variable "
                                 f"{name!r}{did_you_mean(name, self._vars)}.")
        return self._vars[name]

    def _map_ports(self, param, mapping, causalities) -> dict[str, list[str]]:
        if mapping is None:
            return {v.name: [v.name] for v in self._vars.values()
                    if v.causality in causalities and v.type in ("Real", "Float64")}
        out = {}
        for port, names in mapping.items():
            names = [names] if isinstance(names, str) else list(names)
            for n in names:
                var = self._var(param, n)
                if var.causality not in causalities:
                    raise ParameterError(f"`{param}`: {n!r} is a {var.causality} of the FMU, "
                                         f"not an {causalities[0]}.")
                if var.type not in ("Real", "Float64"):
                    raise ParameterError(f"`{param}`: {n!r} is of type {var.type}; only real "
                                         f"variables are mapped.")
            out[port] = names
        return out

    # -- the chokepoint -----------------------------------------------------------------------
    def _call(self, function: str, fn, *args, **kwargs):
        from fmpy.fmi1 import FMICallException

        try:
            return fn(*args, **kwargs)
        except FMICallException as exc:
            status = _STATUS[exc.status] if 0 <= exc.status < len(_STATUS) else str(exc.status)
            self._release()
            raise FMUError(f"FMU block {self.name!r} ({self.path.name})", function=exc.function,
                           status=status, log=self.log) from None
        except Exception as exc:
            self._release()
            raise FMUError(f"FMU block {self.name!r} ({self.path.name}): {function} failed: "
                           f"{exc}", function=function, status="Error", log=self.log) from None

    def _logger2(self, env, instance, status, category, message):
        self.log.append(f"[{_STATUS[status] if 0 <= status < 6 else status}] "
                        f"{(message or b'').decode(errors='replace')}")

    def _logger3(self, env, status, category, message):
        self.log.append(f"[{_STATUS[status] if 0 <= status < 6 else status}] "
                        f"{(message or b'').decode(errors='replace')}")

    # -- block protocol -----------------------------------------------------------------------
    def initialize(self, t0: float) -> None:
        from fmpy import extract

        self._release()
        self.log = []
        self._unzipped = extract(str(self.path))
        ident = self.md.coSimulation.modelIdentifier
        kw = dict(guid=self.md.guid, unzipDirectory=self._unzipped, modelIdentifier=ident,
                  instanceName=self.name)
        if self.fmi == 2:
            from fmpy import fmi2

            self._fmu = fmu = self._call("load", fmi2.FMU2Slave, **kw)
            cb = fmi2.fmi2CallbackFunctions()
            cb.logger = fmi2.fmi2CallbackLoggerTYPE(self._logger2)
            cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmi2.calloc)
            cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmi2.free)
            try:
                # The FMI 2 logger is variadic; fmpy's native proxy formats the message
                # before it reaches our Python callback.
                from fmpy.logging import addLoggerProxy
                addLoggerProxy(ctypes.byref(cb))
            except Exception:  # noqa: BLE001 - without the proxy we still get the raw format
                pass
            self._callbacks = cb
            self._call("fmi2Instantiate", fmu.instantiate, False, cb, self.logging)
            self._call("fmi2SetupExperiment", fmu.setupExperiment, None, t0)
            self._call("fmi2EnterInitializationMode", fmu.enterInitializationMode)
            self._set_params(fmu.fmi2SetReal, "fmi2SetReal")
            self._call("fmi2ExitInitializationMode", fmu.exitInitializationMode)
            self._get, self._set = fmu.fmi2GetReal, fmu.fmi2SetReal
            self._step = lambda t, h: fmu.fmi2DoStep(fmu.component, t, h, fmi2.fmi2True)
        else:
            from fmpy import fmi3

            self._fmu = fmu = self._call("load", fmi3.FMU3Slave, **kw)
            self._call("fmi3InstantiateCoSimulation", fmu.instantiate, False, self.logging,
                       False, False, self._logger3)
            self._call("fmi3EnterInitializationMode", fmu.enterInitializationMode, None, t0)
            self._set_params(lambda c, vr, n, v: fmu.fmi3SetFloat64(c, vr, n, v, n),
                             "fmi3SetFloat64")
            self._call("fmi3ExitInitializationMode", fmu.exitInitializationMode)
            self._get = lambda c, vr, n, v: fmu.fmi3GetFloat64(c, vr, n, v, n)
            self._set = lambda c, vr, n, v: fmu.fmi3SetFloat64(c, vr, n, v, n)
            self._step = lambda t, h: fmu.doStep(t, h, True)
        self._t0 = t0

    def _set_params(self, setter, fname: str) -> None:
        if not self.parameters:
            return
        vrs = (ctypes.c_uint32 * len(self.parameters))(*self.parameters)
        vals = (ctypes.c_double * len(self.parameters))(*self.parameters.values())
        self._call(fname, setter, self._fmu.component, vrs, len(self.parameters), vals)

    def output(self, t: float) -> None:
        if self._fmu is None:
            raise FMUError(f"FMU block {self.name!r} is not initialised (or was closed).")
        n = len(self._out_vr)
        if n:
            self._call("fmi%dGet" % self.fmi, self._get, self._fmu.component, self._out_vr, n,
                       self._out_buf)
        y, out = self.y, self._out_np
        for port, sl in self._out_slices:
            y[port] = out[sl].copy()

    def do_step(self, t: float, h: float) -> None:
        buf, u = self._in_np, self.u
        for port, sl in self._in_slices:
            buf[sl] = u[port]
        n = len(self._in_vr)
        if n:
            self._call("fmi%dSet" % self.fmi, self._set, self._fmu.component, self._in_vr, n,
                       self._in_buf)
        self._call(f"fmi{self.fmi}DoStep", self._step, t, h)

    @property
    def supports_rollback(self) -> bool:
        return self.can_rollback

    def get_state(self):
        if not self.can_rollback:
            raise NotImplementedError(f"the FMU {self.path.name!r} cannot get and set its "
                                      f"state (canGetAndSetFMUstate is false).")
        f = self._fmu
        return self._call("getFMUState", f.getFMUstate if self.fmi == 2 else f.getFMUState)

    def set_state(self, state) -> None:
        f = self._fmu
        self._call("setFMUState", f.setFMUstate if self.fmi == 2 else f.setFMUState, state)

    def free_state(self, state) -> None:
        f = self._fmu
        self._call("freeFMUState", f.freeFMUstate if self.fmi == 2 else f.freeFMUState, state)

    def close(self) -> None:
        if self._fmu is not None:
            try:
                self._fmu.terminate()
            except Exception:  # noqa: BLE001 - closing after an error must still free
                pass
        self._release()

    def _release(self) -> None:
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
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


def _slices(mapping: dict[str, list[str]]) -> list[tuple[str, slice]]:
    out, k = [], 0
    for port, names in mapping.items():
        out.append((port, slice(k, k + len(names))))
        k += len(names)
    return out
