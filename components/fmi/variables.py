"""FMI variables as typed values: the type table of FMI 1.0, 2.0 and 3.0, array sizes,
element names (``u[2]``), conversion and checking of values by the variable's
type, and the transfer buffers that move a block's ports to and from the FMU.

How the types appear in a block
-------------------------------
Numeric variables are signals: Float64/Real, Float32, every integer kind
(Int8 .. UInt64, FMI 2 Integer), Boolean (0.0 or 1.0) and Enumeration (the
item's integer value). An FMI 3 array is one port of its flattened size
(row-major; dimensions given by structural parameters are resolved), and
``name[k]`` (1-based, as FMI names array elements) maps one element. A port whose
elements are all Int64 (or all UInt64) carries an int64 (uint64) array, so
64-bit values pass exactly; other ports carry float arrays. Values sent to the
FMU are converted by the variable's type: Float32 rounds; integer kinds,
Boolean and Enumeration must be exact members of the type (an error otherwise).
String and Binary variables are ports too (scalar ones): their arrays are numpy
object arrays of one ``str`` / ``bytes`` (recorded as such in the trace), set and
read through the FMU's String/Binary functions; they can also be parameters and
are read and written with ``FMUBlock.get_value`` / ``set_value``.
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from hycosim.automaton.exceptions import ParameterError

__all__ = ["Element", "Group", "TypeInfo", "convert_value", "enum_values", "is_signal", "is_text",
           "type_info"]

_INT_BITS = {"Int8": (True, 8), "UInt8": (False, 8), "Int16": (True, 16), "UInt16": (False, 16),
             "Int32": (True, 32), "UInt32": (False, 32), "Int64": (True, 64),
             "UInt64": (False, 64), "Integer": (True, 32)}
_CTYPE = {(True, 8): ctypes.c_int8, (False, 8): ctypes.c_uint8, (True, 16): ctypes.c_int16,
          (False, 16): ctypes.c_uint16, (True, 32): ctypes.c_int32,
          (False, 32): ctypes.c_uint32, (True, 64): ctypes.c_int64,
          (False, 64): ctypes.c_uint64}


@dataclass(frozen=True)
class TypeInfo:
    """How one FMI type is exchanged: the Get/Set function suffix (FMI 2 Integer
    covers Enumeration, FMI 3 Int64 does), its C type, and the range of values."""

    name: str           #: the variable's type as fmpy reports it
    fn: str             #: suffix of fmi{2,3}Get/Set
    ctype: Any          #: ctypes type of the buffer (None for String/Binary)
    lo: float = -np.inf
    hi_excl: float = np.inf   #: exclusive upper bound (exact in float64 for every kind)
    integral: bool = False

    @property
    def numeric(self) -> bool:
        return self.ctype is not None

    def describe(self) -> str:
        if self.name == "Boolean":
            return "0/1 or a bool"
        if self.integral:
            return f"integers in [{int(self.lo)}, {int(self.hi_excl) - 1}]"
        return "real numbers"


def type_info(type_name: str, fmi: int) -> TypeInfo:
    """The :class:`TypeInfo` of an fmpy variable type under FMI ``fmi``."""
    if type_name in ("Real", "Float64"):
        return TypeInfo(type_name, "Real" if fmi <= 2 else "Float64", ctypes.c_double)
    if type_name == "Float32":
        return TypeInfo(type_name, "Float32", ctypes.c_float)
    if type_name == "Boolean":
        # fmi1Boolean is a char, fmi2Boolean an int, fmi3Boolean a bool
        ctype = {1: ctypes.c_int8, 2: ctypes.c_int32}.get(fmi, ctypes.c_bool)
        return TypeInfo(type_name, "Boolean", ctype,
                        0.0, 2.0, True)
    if type_name in ("String", "Binary"):
        return TypeInfo(type_name, type_name, None)
    if type_name == "Enumeration":
        signed, bits = (True, 32) if fmi <= 2 else (True, 64)
        fn = "Integer" if fmi <= 2 else "Int64"
    elif type_name in _INT_BITS:
        signed, bits = _INT_BITS[type_name]
        fn = "Integer" if fmi <= 2 else type_name
    else:
        raise ParameterError(f"the FMI type {type_name!r} is not supported (clocks are not "
                             f"signals).")
    lo = -(2.0 ** (bits - 1)) if signed else 0.0
    hi = 2.0 ** (bits - 1) if signed else 2.0 ** bits
    return TypeInfo(type_name, fn, _CTYPE[(signed, bits)], lo, hi, True)


def is_signal(var) -> bool:
    """Whether ``var`` can be a numeric signal (every type but String, Binary and Clock)."""
    return var.type not in ("String", "Binary", "Clock")


def is_text(var) -> bool:
    """Whether ``var`` is a String or Binary variable (a port of ``str`` / ``bytes``)."""
    return var.type in ("String", "Binary")


def enum_values(var) -> set[int] | None:
    """The item values of an enumeration variable (None when it is not one)."""
    if var.type != "Enumeration" or var.declaredType is None:
        return None
    return {int(it.value) for it in var.declaredType.items}


def enum_names(var) -> dict[str, int]:
    if var.type != "Enumeration" or var.declaredType is None:
        return {}
    return {it.name: int(it.value) for it in var.declaredType.items}


def convert_value(param: str, var, fmi: int, value, size: int):
    """Check ``value`` for ``var`` (of ``size`` elements) and convert it: a list of
    Python numbers (numeric types), a ``str`` or ``bytes``. Raises ParameterError
    naming the variable, its type and the value."""
    t = type_info(var.type, fmi)
    where = f"`{param}`: {var.name!r} is a{'n' if var.type[0] in 'AEIOU' else ''} {var.type} "
    if var.type == "String":
        if not isinstance(value, str):
            raise ParameterError(where + f"variable; got {value!r} ({type(value).__name__}), "
                                 f"expected a str.")
        return value
    if var.type == "Binary":
        if not isinstance(value, (bytes, bytearray)):
            raise ParameterError(where + f"variable; got {value!r} ({type(value).__name__}), "
                                 f"expected bytes.")
        return bytes(value)
    names = enum_names(var)
    vals = list(value) if isinstance(value, (list, tuple, np.ndarray)) else [value]
    if len(vals) != size:
        raise ParameterError(where + f"variable of {size} element(s); got {len(vals)} "
                             f"value(s): {value!r}.")
    out: list[int | float] = []
    for x in vals:
        if isinstance(x, str) and x in names:
            x = names[x]
        if isinstance(x, (bool, np.bool_)) and var.type != "Boolean":
            raise ParameterError(where + f"variable; got the bool {x!r}.")
        if not isinstance(x, (int, float, np.integer, np.floating, bool, np.bool_)):
            raise ParameterError(where + f"variable; got {x!r} ({type(x).__name__}), "
                                 f"expected {t.describe()}"
                                 + (f" or one of {sorted(names)}" if names else "") + ".")
        if t.integral:
            if isinstance(x, (float, np.floating)) and not float(x).is_integer():
                raise ParameterError(where + f"variable; got {x!r}, expected {t.describe()}.")
            xi = int(x)
            if not (t.lo <= xi < t.hi_excl):
                raise ParameterError(where + f"variable; got {x!r}, expected {t.describe()}.")
            allowed = enum_values(var)
            if allowed is not None and xi not in allowed:
                raise ParameterError(where + f"variable; got {x!r}, expected one of the item "
                                     f"values {sorted(allowed)} ({', '.join(names)}).")
            out.append(xi)
        else:
            out.append(float(x))
    _within_declared(where, var, out)
    return out


def _within_declared(where: str, var, values) -> None:
    """The ``min`` / ``max`` the modelDescription declares for ``var``, if any."""
    for bound, bad in (("min", lambda x, b: x < b), ("max", lambda x, b: x > b)):
        raw = getattr(var, bound, None)
        if raw is None or var.type == "Enumeration":
            continue
        try:
            b = float(raw)
        except ValueError:
            continue
        for x in values:
            if bad(x, b):
                raise ParameterError(where + f"variable declared with {bound}={raw}; got "
                                     f"{x!r}.")


@dataclass
class Element:
    """One element of a port: variable, 0-based element index, its variable's size."""

    var: Any
    k: int
    size: int


class Group:
    """Every variable of one Get/Set function that a direction moves: the value
    references and a buffer holding all their elements (arrays move whole)."""

    def __init__(self, info: TypeInfo, vars_sizes: Sequence[tuple[Any, int]]):
        self.info = info
        self.vars = [v for v, _ in vars_sizes]
        self.offset: dict[str, int] = {}
        n = 0
        for v, size in vars_sizes:
            self.offset[v.name] = n
            n += size
        self.n = n
        self.vr = (ctypes.c_uint32 * len(self.vars))(*[v.valueReference for v in self.vars])
        self.buf = (info.ctype * max(n, 1))()
        self.np = np.ctypeslib.as_array(self.buf)[:n]
