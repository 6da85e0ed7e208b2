"""The FMU instance behind an FMU block: reading and checking the modelDescription,
loading and instantiating through fmpy, the one chokepoint every FMI call goes
through, logging, start values, rollback and freeing.

Every call into the FMU goes through one chokepoint that turns a bad status
into an :class:`~automaton.exceptions.FMUError` carrying the FMI function, its
status and the messages *this* instance logged (each instance has its own
logger); the instance is freed on close and on error, and any later call
raises a clear FMUError instead of touching freed memory.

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
import os
import shutil
import sys
import weakref
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from fmpy.fmi1 import FMICallException
from hycosim.automaton.exceptions import FMUError, ParameterError, SimulationTerminated

from .ports import _FMUHost, _reraise, _unchecked
from .variables import convert_value, type_info

__all__ = ["MAX_COMPRESSION_RATIO", "MAX_ENTRIES", "MAX_MODEL_DESCRIPTION_BYTES",
           "MAX_UNPACKED_BYTES", "FMUInstance", "check_archive", "check_entries",
           "read_description"]

_STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]

#: Limits an FMU archive must keep before anything is extracted or parsed: the total
#: unpacked size, the compression ratio of any entry larger than 1 MiB (a zip bomb
#: unpacks a thousand times or more), and the modelDescription's size.
MAX_UNPACKED_BYTES = 2 * 2**30
MAX_COMPRESSION_RATIO = 200.0
MAX_MODEL_DESCRIPTION_BYTES = 32 * 2**20
#: The most entries an archive (an FMU, an SSP) may hold: past it, unpacking costs the
#: file system more than any model needs (a zip of a million empty files).
MAX_ENTRIES = 10_000


def check_entries(infos: list[zipfile.ZipInfo], where: str,
                  error: type[Exception] = FMUError) -> None:
    """Refuse an archive's entries before extraction (an FMU's, an SSP's): more than
    :data:`MAX_ENTRIES` of them; one whose path is absolute, holds a backslash, a drive or
    ``..``; one name twice (also in another case: the later copy would silently replace
    the earlier); an entry larger than 1 MiB that unpacks more than
    :data:`MAX_COMPRESSION_RATIO` times its packed size; more than
    :data:`MAX_UNPACKED_BYTES` in all. Each is one ``error`` naming ``where`` (the
    archive) and the entry."""
    if len(infos) > MAX_ENTRIES:
        raise error(f"{where} holds {len(infos)} entries, more than MAX_ENTRIES = "
                    f"{MAX_ENTRIES}; refused before extraction.")
    total = 0
    seen: dict[str, str] = {}
    for info in infos:
        name = info.filename
        parts = name.split("/")
        if name.startswith("/") or "\\" in name or ".." in parts or \
                (len(name) > 1 and name[1] == ":"):
            raise error(f"{where}: the entry {name!r} is not a relative path inside the "
                        f"archive (absolute, a drive, a backslash or '..').")
        key = name.rstrip("/").casefold()
        if key in seen:
            same = "" if seen[key] == name else f" (as {seen[key]!r})"
            raise error(f"{where} holds the entry {name!r} twice{same}: one copy would "
                        f"silently replace the other; refused before extraction.")
        seen[key] = name
        total += info.file_size
        if info.file_size > 2**20 and \
                info.file_size > MAX_COMPRESSION_RATIO * max(info.compress_size, 1):
            raise error(f"{where}: the entry {name!r} unpacks {info.file_size} bytes from "
                        f"{info.compress_size} (more than {MAX_COMPRESSION_RATIO:g} times: "
                        f"a zip bomb?); refused before extraction.")
    if total > MAX_UNPACKED_BYTES:
        raise error(f"{where} unpacks {total} bytes, more than MAX_UNPACKED_BYTES = "
                    f"{MAX_UNPACKED_BYTES}; refused before extraction.")


def check_archive(path: str | Path) -> None:
    """Refuse an FMU archive before extraction: its entries by :func:`check_entries`; a
    modelDescription.xml above :data:`MAX_MODEL_DESCRIPTION_BYTES` or missing. Each is
    one :class:`~automaton.exceptions.FMUError` naming the FMU and the entry."""
    path = Path(path)
    where = f"the FMU {str(path)!r}"
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise FMUError(f"{where} is not a readable zip archive: {exc}") from None
    check_entries(infos, where)
    for info in infos:
        if info.filename == "modelDescription.xml" and \
                info.file_size > MAX_MODEL_DESCRIPTION_BYTES:
            raise FMUError(f"{where}: the entry 'modelDescription.xml' has {info.file_size} "
                           f"bytes, more than MAX_MODEL_DESCRIPTION_BYTES = "
                           f"{MAX_MODEL_DESCRIPTION_BYTES}; refused before parsing.")
    if "modelDescription.xml" not in {i.filename for i in infos}:
        raise FMUError(f"{str(path)!r} is not an FMU: it has no modelDescription.xml.")

#: The attribute that identifies an FMU's build, by FMI version (its instances check it).
_TOKEN = {"1.0": "guid", "2.0": "guid", "3.0": "instantiationToken"}


def _check_description(path: Path) -> None:
    """What fmpy's reader would stumble over with Python's words (``'NoneType' object has
    no attribute 'encode'``): a modelDescription without its GUID (instantiation token),
    or a variable without a name or a valueReference, text that is not in its declared
    encoding, XML that is not well-formed; one :class:`FMUError` naming the FMU and what
    is wrong."""
    import re
    from xml.etree import ElementTree as ET

    try:
        with zipfile.ZipFile(path) as z:
            data = z.read("modelDescription.xml")
    except (KeyError, OSError, zipfile.BadZipFile, ValueError):
        return  # (check_archive has said what is wrong with the archive)
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        declared = re.match(rb'<\?xml[^>]*encoding=["\']([A-Za-z0-9._-]+)', data)
        encoding = declared.group(1).decode() if declared else "utf-8"
        try:
            data.decode(encoding)
        except UnicodeDecodeError as bad:  # fmpy would name a file that does not exist
            said = "the encoding its XML declaration gives" if declared else \
                "XML's encoding without a declaration"
            raise FMUError(f"{str(path)!r}: its modelDescription.xml is not {encoding} text "
                           f"({said}): byte {bad.start} is {data[bad.start]:#04x}.") from None
        except LookupError:
            pass
        raise FMUError(f"{str(path)!r}: its modelDescription.xml is not well-formed XML: "
                       f"{exc}.") from None
    version = root.get("fmiVersion", "")
    token = _TOKEN.get(version)
    if token is not None and not root.get(token):
        raise FMUError(f"{str(path)!r}: its modelDescription (FMI {version}) has no `{token}`, "
                       f"which every FMU carries to check its instances; rebuild or re-export "
                       f"the FMU.")
    variables = root.find("ModelVariables")
    for k, v in enumerate([] if variables is None else list(variables), 1):
        if not isinstance(v.tag, str) or v.tag in ("Dimension", "Annotations"):
            continue
        name = v.get("name")
        missing = [a for a in ("name", "valueReference") if v.get(a) in (None, "")]
        if missing:
            who = f"{name!r}" if name else f"number {k}"
            raise FMUError(f"{str(path)!r}: its modelDescription's variable {who} has no "
                           f"`{missing[-1]}`; every variable needs a name and a "
                           f"valueReference.")


def read_description(path: str | Path, interface: str = "cs"):
    """Check that ``path`` is an FMI 1.0/2.0/3.0 FMU with the ``interface`` ('cs' for
    co-simulation, 'me' for model exchange, 'se' for scheduled execution, 'any' for
    co-simulation or model exchange); return fmpy's ModelDescription. The archive is
    checked (:func:`check_archive`) before its modelDescription is read."""
    from fmpy import read_model_description

    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"`path`: the FMU {str(path)!r} does not exist.")
    if not zipfile.is_zipfile(path):
        raise FMUError(f"{str(path)!r} is not an FMU: it is not a zip archive.")
    check_archive(path)
    _check_description(path)
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:
        raise FMUError(f"{str(path)!r}: the modelDescription cannot be read: {exc}") from None
    if md.fmiVersion not in ("1.0", "2.0", "3.0"):
        raise FMUError(f"{str(path)!r} is an FMI {md.fmiVersion} FMU; FMI 1.0, 2.0 and 3.0 "
                       f"are supported.")
    if md.fmiVersion == "1.0" and (interface == "me" or md.coSimulation is None):
        raise FMUError(f"{str(path)!r} is an FMI 1.0 model-exchange FMU; FMI 1.0 is supported "
                       f"for co-simulation only (FMUBlock).")
    have = [k for k, a in (("co-simulation", md.coSimulation), ("model exchange",
                                                                md.modelExchange),
                           ("scheduled execution", getattr(md, "scheduledExecution", None)))
            if a is not None]
    se = getattr(md, "scheduledExecution", None)
    want = {"cs": md.coSimulation, "me": md.modelExchange, "se": se,
            "any": md.coSimulation or md.modelExchange}[interface]
    if want is None:
        what = {"cs": "co-simulation", "me": "model exchange", "se": "scheduled execution",
                "any": "co-simulation or model exchange"}[interface]
        use = {"cs": " (use FMUModelExchangeBlock)" if md.modelExchange is not None else
               " (use FMUScheduledBlock)" if se is not None else "",
               "me": " (use FMUBlock)" if md.coSimulation is not None else "",
               "se": " (use FMUBlock)" if md.coSimulation is not None else "",
               "any": ""}[interface]
        raise FMUError(f"{str(path)!r} does not provide {what}; it provides "
                       f"{' and '.join(have) or 'no interface'}{use}.")
    return md


# FMI 2 loggers: fmpy's native proxy formats the variadic message and calls one
# Python function for every instance, so the instance is found by the

# componentEnvironment pointer each block registers here.
_FMI2_LOGS: weakref.WeakValueDictionary[int, FMUInstance] = weakref.WeakValueDictionary()
_KEYS = itertools.count(1)
_FMI2_LOGGER = None


def _fmi2_logger(env, instance, status, category, message):
    block = _FMI2_LOGS.get(env or 0)
    if block is not None:
        block._log(status, message)


class FMUInstance(_FMUHost):
    """Mixin of the FMU blocks: the fmpy instance's lifecycle. Expects ``path``,
    ``md``, ``fmi``, ``_vars``, ``parameters``, ``name`` and ``_interface`` (set
    by the block) and ``_var``/``size_of`` (:class:`~components.fmi.ports.FMUPorts`)."""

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
        """Load, instantiate, configure (FMI 3 structural parameters), set the start
        values and enter initialisation; returns the fmpy FMU."""
        from fmpy import extract

        global _FMI2_LOGGER
        self._release()
        self.log = []
        self._condition = "being initialised"
        check_archive(self.path)  # the file may have changed since the block was built
        try:
            self._unzipped = extract(str(self.path))
        except Exception as exc:  # fmpy's own refusals, in our error type
            self._condition = "not initialised (extraction failed)"
            raise FMUError(f"FMU block {self.name!r}: the FMU {str(self.path)!r} cannot be "
                           f"extracted: {exc}", function="extract", status="Error") from None
        caps = self._caps()
        kw = dict(guid=self.md.guid, unzipDirectory=self._unzipped,
                  modelIdentifier=caps.modelIdentifier, instanceName=self.name)
        if self.fmi == 1:
            from fmpy import fmi1

            self._fmu = fmu = self._load(fmi1.FMU1Slave, kw)
            # fmpy 0.3 declares the fmiStatus of several FMI 1.0 co-simulation functions
            # (fmiDoStep, fmiInitializeSlave, fmiGet*Status, ...) as a char*: a status
            # other than OK would be read as a string pointer (a crash) and never checked
            for name, f in getattr(fmu, "_functions", {}).items():
                if f.restype is ctypes.c_char_p and name not in ("fmi1GetTypesPlatform",
                                                                 "fmi1GetVersion"):
                    f.restype = ctypes.c_int
            cb = fmi1.fmi1CallbackFunctions()
            # FMI 1.0 passes the callbacks by value and names no environment: one logger
            # per instance (a closure kept alive with the block)
            cb.logger = fmi1.fmi1CallbackLoggerTYPE(
                lambda comp, name, status, category, message: self._log(status, message))
            cb.allocateMemory = fmi1.fmi1CallbackAllocateMemoryTYPE(fmi1.calloc)
            cb.freeMemory = fmi1.fmi1CallbackFreeMemoryTYPE(fmi1.free)
            self._callbacks = cb
            self._call("fmiInstantiateSlave", fmu.instantiate, functions=cb,
                       loggingOn=self.logging)
            if not fmu.component:
                self._fail("fmiInstantiateSlave returned NULL")
                raise FMUError(f"FMU block {self.name!r} ({self.path.name}): "
                               f"fmiInstantiateSlave failed", function="fmiInstantiateSlave",
                               status="Error", log=self.log)
            # start values before fmiInitializeSlave (FMUBlock.initialize calls it)
            self._set_values(self.parameters)
        elif self.fmi == 2:
            from fmpy import fmi2

            cls = fmi2.FMU2Slave if self._interface == "cs" else fmi2.FMU2Model
            self._fmu = fmu = self._load(cls, kw)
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
            # start values before initialisation, as FMI and SSP define them
            self._set_values(self.parameters)
            self._call("fmi2EnterInitializationMode", fmu.enterInitializationMode)
        else:
            from fmpy import fmi3

            if self._interface == "cs":
                self._fmu = fmu = self._load(fmi3.FMU3Slave, kw)
                # the intermediate-update callback where the FMU provides it, else NULL
                self._call("fmi3InstantiateCoSimulation", fmu.instantiate, False, self.logging,
                           self.event_mode, self.early_return, self._logger3,
                           **self._intermediate_args())
            elif self._interface == "se":
                self._fmu = fmu = self._load(fmi3.FMU3ScheduledExecution, kw)
                self._instantiate_se(fmu)
            else:
                self._fmu = fmu = self._load(fmi3.FMU3Model, kw)
                self._call("fmi3InstantiateModelExchange", fmu.instantiate, False,
                           self.logging, self._logger3)
            structural = {k: v for k, v in self.parameters.items()
                          if self._vars[k].causality == "structuralParameter"}
            if structural:
                self._call("fmi3EnterConfigurationMode", fmu.enterConfigurationMode)
                self._set_values(structural)
                self._call("fmi3ExitConfigurationMode", fmu.exitConfigurationMode)
            self._set_values({k: v for k, v in self.parameters.items() if k not in structural})
            self._call("fmi3EnterInitializationMode", fmu.enterInitializationMode, None, t0)
        self._bind_transfer(fmu)
        self._condition = "initialising"
        return fmu

    def _caps(self):
        """The modelDescription's element of the block's interface."""
        return {"cs": self.md.coSimulation, "me": self.md.modelExchange,
                "se": getattr(self.md, "scheduledExecution", None)}[self._interface]

    def _instantiate_se(self, fmu) -> None:
        """``fmi3InstantiateScheduledExecution`` with the block's logger and its clock-update
        callback (preemption locks: no-ops, the block runs the partitions in turn)."""
        from fmpy import fmi3

        def noop():
            return None

        # kept with the instance: the FMU calls them until it is freed
        self._callbacks = (fmi3.fmi3LogMessageCallback(self._logger3),
                           fmi3.fmi3ClockUpdateCallback(self._clock_update),
                           fmi3.fmi3LockPreemptionCallback(noop),
                           fmi3.fmi3UnlockPreemptionCallback(noop))
        resources = os.path.join(fmu.unzipDirectory, "resources") + os.path.sep
        fmu.component = self._call(
            "fmi3InstantiateScheduledExecution", fmu.fmi3InstantiateScheduledExecution,
            self.name.encode(), self.md.guid.encode(), resources.encode(), False,
            self.logging, None, *self._callbacks)
        if not fmu.component:
            self._fail("fmi3InstantiateScheduledExecution returned NULL")
            raise FMUError(f"FMU block {self.name!r} ({self.path.name}): "
                           f"fmi3InstantiateScheduledExecution failed",
                           function="fmi3InstantiateScheduledExecution", status="Error",
                           log=self.log)

    def _clock_update(self, env) -> None:
        """Scheduled execution's clock-update callback (see FMUScheduledBlock)."""

    def _intermediate_args(self) -> dict[str, Any]:
        """Co-simulation's intermediate-update keywords (see FMUBlock): none here."""
        return {}

    def _load(self, cls, kw: dict):
        """fmpy's ``cls(**kw)``, which loads the FMU's shared library from inside its
        folder: the working folder is restored whatever happens (fmpy leaves it in the
        unzipped folder when the library fails to load, and that folder is removed
        next), and a library that cannot be loaded is one FMUError line naming it."""
        try:
            cwd: str | None = os.getcwd()
        except FileNotFoundError:  # already gone (an earlier failure elsewhere)
            cwd = None
        try:
            return cls(**kw)
        except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exceptions here
            if cwd is not None:
                os.chdir(cwd)
            why = self._load_failure(str(exc), kw)
            self._fail("the shared library cannot be loaded")
            self._condition = "not initialised (the shared library cannot be loaded)"
            raise FMUError(f"FMU block {self.name!r} ({self.path.name}): {why}") from None
        finally:
            if cwd is not None and _cwd() != cwd:
                os.chdir(cwd)

    def _load_failure(self, message: str, kw: dict) -> str:
        """What fmpy's load error means, in one line, with the library's path inside the
        archive (the unzipped folder is temporary)."""
        root = str(kw["unzipDirectory"])
        lib = next((w.rstrip(".") for w in message.split() if w.startswith(root)), "")
        rel = os.path.relpath(lib, root) if lib else "its shared library"
        if message.startswith("Cannot find shared library"):
            have = sorted(str(p.relative_to(root)) for p in Path(root, "binaries").rglob("*")
                          if p.is_file()) if Path(root, "binaries").is_dir() else []
            return (f"the shared library {rel} is not in the archive (no binary for this "
                    f"platform); it holds {', '.join(have) or 'no binaries'}.")
        reason = message.split(lib, 1)[-1].strip(" .") if lib else message
        reason = " ".join(reason.replace(root + os.sep, "").split())  # one line
        return f"the shared library {rel} cannot be loaded: {reason}."

    def _set_values(self, values: Mapping[str, Any]) -> None:
        """Set converted values (see convert_value) grouped by Set function."""
        fmu = self._live()
        by_fn: dict[str, list] = {}
        for name, val in values.items():
            by_fn.setdefault(type_info(self._vars[name].type, self.fmi).fn, []).append(
                (self._vars[name], val))
        for fn, items in by_fn.items():
            vrs = [v.valueReference for v, _ in items]
            if fn == "String" and self.fmi == 1:
                texts = (ctypes.c_char_p * len(vrs))(*[x.encode() for _, x in items])
                self._status_call(fmu, "fmi1SetString", (ctypes.c_uint32 * len(vrs))(*vrs),
                                  len(vrs), texts)
            elif fn == "String":
                self._call(f"fmi{self.fmi}SetString", fmu.setString, vrs,
                           [x for _, x in items])
            elif fn == "Binary":
                self._call("fmi3SetBinary", fmu.setBinary, vrs, [x for _, x in items])
            else:
                flat = [x for _, xs in items for x in xs]
                info = type_info(items[0][0].type, self.fmi)
                vr = (ctypes.c_uint32 * len(vrs))(*vrs)
                buf = (info.ctype * len(flat))(*flat)
                self._status_call(fmu, f"fmi{self.fmi}Set{fn}", vr, len(vrs), buf,
                                  *((len(flat),) if self.fmi == 3 else ()))

    def _status_call(self, fmu, name: str, *args) -> None:
        """``name(component, *args)`` through the FMU's own function (sizes as size_t),
        its status checked as the chokepoint does."""
        fn = _unchecked(fmu, name)
        status = fn(ctypes.c_void_p(fmu.component),
                    *[ctypes.c_size_t(a) if isinstance(a, int) else a for a in args])
        if status > 1:
            self._call(name, _reraise, FMICallException(name, status))

    def set_value(self, name: str, value) -> None:
        """Set a variable now (a tunable parameter or input between steps, any
        type including String and Binary), converted and checked by its type."""
        self._live()
        var = self._var("name", name)
        if not (var.causality == "input" or (var.causality == "parameter"
                                             and var.variability == "tunable")):
            raise ParameterError(f"`name`: {name!r} is a {var.variability} {var.causality}; "
                                 f"only inputs and tunable parameters can be set during a run.")
        self._sent = False  # a port that maps it sets it again at the next transfer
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
        self._status_call(fmu, f"fmi{self.fmi}Get{info.fn}", (ctypes.c_uint32 * 1)(*vr), 1,
                          buf, *((n,) if self.fmi == 3 else ()))
        return [bool(x) for x in buf] if var.type == "Boolean" else list(buf)

    # -- any variable recorded ---------------------------------------------------------------
    def variable_size(self, name: str) -> int:
        """The number of elements of a numeric variable (any causality: locals,
        parameters, calculated parameters), for ``Master(record=...)``; a
        ParameterError for an unknown or non-numeric one."""
        var = self._var("record", name)
        if var.type in ("String", "Binary", "Clock"):
            raise ParameterError(f"`record`: {name!r} of the FMU {self.path.name!r} is a "
                                 f"{var.type} variable; only numeric variables are recorded "
                                 f"(a String or Binary output is a port).")
        return self.size_of(var)

    def variables_reader(self, names: list[str]):
        """A function returning ``{name: float array}`` for the variables ``names`` of the
        running instance, read with one Get call per type."""
        fmu = self._live()
        groups: dict[str, list] = {}
        for n in names:
            var = self._var("record", n)
            groups.setdefault(type_info(var.type, self.fmi).fn, []).append(var)
        calls = []
        for vs in groups.values():
            info = type_info(vs[0].type, self.fmi)
            sizes = [self.size_of(v) for v in vs]
            vr = (ctypes.c_uint32 * len(vs))(*[v.valueReference for v in vs])
            buf = (info.ctype * sum(sizes))()
            calls.append((f"fmi{self.fmi}Get{info.fn}", vr, len(vs), buf,
                          (sum(sizes),) if self.fmi == 3 else (), vs, sizes))

        def read() -> dict[str, np.ndarray]:
            out = {}
            for name, vr, n, buf, extra, vs, sizes in calls:
                self._status_call(fmu, name, vr, n, buf, *extra)
                at = 0
                for v, k in zip(vs, sizes, strict=True):
                    out[v.name] = np.array(buf[at:at + k], dtype=float)
                    at += k
            return out
        return read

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
        if self.fmi == 1:
            raise NotImplementedError(f"the FMU {self.path.name!r} is an FMI 1.0 FMU: FMI 1.0 "
                                      f"has no FMU state to get and set (no rollback, so no "
                                      f"event location across it).")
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
        self._sent = False  # the restored FMU holds the snapshot's inputs: send them again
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
        try:  # the outputs at the termination time: the trace's last sample
            self._pull_outputs()
        except Exception:  # noqa: BLE001 - an FMU that refuses keeps its last outputs
            pass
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
        # Not while the interpreter shuts down: an FMU's freeInstance may run code (a
        # pythonfmu slave is Python) against a half-finalised interpreter; the OS frees
        # the process's memory anyway (the unzipped copy is still removed).
        if sys.is_finalizing():
            self._fmu = None
        try:
            self._release()
        except Exception:  # noqa: BLE001
            pass


def _cwd() -> str | None:
    try:
        return os.getcwd()
    except FileNotFoundError:
        return None


class _StateHandle:
    """An FMU state of an FMU that cannot serialise; freed when garbage collected,
    unless its instance is gone (the instance frees its states with itself)."""

    def __init__(self, block: FMUInstance, state):
        self.owner = weakref.ref(block)
        self.generation = block._key
        self.state = state

    def __del__(self):
        if sys.is_finalizing():  # as FMUInstance.__del__
            return
        b = self.owner()
        if b is not None and b._fmu is not None and b._key == self.generation:
            try:
                b._state_fns()[2](self.state)
            except Exception:  # noqa: BLE001
                pass

