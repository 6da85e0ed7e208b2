"""Units of FMU variables: what a declared unit is in SI base units, and the conversion
between it and the unit a model exchanges.

An FMU declares a variable's unit by name (``unit="deg"``) and may define the name in
its ``UnitDefinitions``: a ``BaseUnit`` with the exponents of the SI base units (kg, m,
s, A, K, mol, cd and rad, which FMI counts as a base unit) and ``factor`` / ``offset``,
so that ``value_SI = factor * value + offset``. Two units convert into each other
exactly when their exponents agree (``deg`` and ``rad``; ``km/h`` and ``m/s``); ``m``
and ``rad`` never do. A ``DisplayUnit`` only says how a tool shows the value: the
value is exchanged in ``unit``, so display units play no part here.

Where the FMU names a unit without a ``BaseUnit`` (many exporters write bare
``<Unit name="m"/>``), the name is looked up in :data:`KNOWN_UNITS`, after
:func:`normalize` has unified its spelling (``m/s^2``, ``m/s2``, ``m.s-2``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hycosim.automaton.exceptions import ParameterError

__all__ = ["KNOWN_UNITS", "SI_BASE", "UnitDef", "declared_unit", "fmu_unit_definitions",
           "normalize", "unit_conversion"]

#: The base units of an FMI ``BaseUnit``, in the order of :attr:`UnitDef.exponents`.
SI_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


@dataclass(frozen=True)
class UnitDef:
    """A unit in SI base units: ``value_SI = factor * value + offset``."""

    exponents: tuple[int, ...]  #: of :data:`SI_BASE`
    factor: float = 1.0
    offset: float = 0.0

    def dimension(self) -> str:
        """The exponents as text, ``"m s-2"``; ``"1"`` when dimensionless."""
        return " ".join(b if e == 1 else f"{b}{e}"
                        for b, e in zip(SI_BASE, self.exponents, strict=True) if e) or "1"


def _u(factor: float = 1.0, **exp: int) -> UnitDef:
    return UnitDef(tuple(exp.get(b, 0) for b in SI_BASE), factor)


_DEG = math.pi / 180.0
#: Units known by name (after :func:`normalize`) when an FMU gives no ``BaseUnit``.
KNOWN_UNITS: dict[str, UnitDef] = {
    "1": _u(), "s": _u(s=1), "ms": _u(1e-3, s=1), "K": _u(K=1),
    "m": _u(m=1), "km": _u(1e3, m=1), "cm": _u(1e-2, m=1), "mm": _u(1e-3, m=1),
    "m/s": _u(m=1, s=-1), "km/h": _u(1 / 3.6, m=1, s=-1),
    "m/s2": _u(m=1, s=-2), "g_n": _u(9.80665, m=1, s=-2),
    "rad": _u(rad=1), "deg": _u(_DEG, rad=1),
    "rad/s": _u(rad=1, s=-1), "deg/s": _u(_DEG, rad=1, s=-1),
    "rpm": _u(2 * math.pi / 60, rad=1, s=-1),
    "rad/s2": _u(rad=1, s=-2), "deg/s2": _u(_DEG, rad=1, s=-2),
    "kg": _u(kg=1), "g": _u(1e-3, kg=1), "kg.m2": _u(kg=1, m=2),
    "N": _u(kg=1, m=1, s=-2), "kN": _u(1e3, kg=1, m=1, s=-2),
    "N.m": _u(kg=1, m=2, s=-2),
}


def normalize(unit: str) -> str:
    """One spelling per unit: FMI unit names are free text (``"m/s^2"``, ``"m/s2"``,
    ``"m.s-2"``, ``"kg*m^2"``, ``"N.m"``, ``"1/s"`` for an angular rate)."""
    u = unit.replace(" ", "").replace("^", "").replace("*", ".").replace("·", ".")
    return {"m.s-2": "m/s2", "m.s-1": "m/s", "rad.s-1": "rad/s", "rad.s-2": "rad/s2",
            "deg.s-1": "deg/s", "deg.s-2": "deg/s2", "1/s": "rad/s", "kgm2": "kg.m2",
            "m2.kg": "kg.m2", "Nm": "N.m", "m.N": "N.m", "degree": "deg", "degrees": "deg",
            "": "1"}.get(u, u)


def fmu_unit_definitions(md) -> dict[str, UnitDef]:
    """The units of an fmpy ``ModelDescription`` that have a ``BaseUnit``, by name."""
    out = {}
    for u in getattr(md, "unitDefinitions", None) or ():
        b = u.baseUnit
        if u.name and b is not None:
            out[u.name] = UnitDef(tuple(int(getattr(b, k) or 0) for k in SI_BASE),
                                  float(b.factor if b.factor is not None else 1.0),
                                  float(b.offset if b.offset is not None else 0.0))
    return out


def declared_unit(var) -> str | None:
    """The unit an fmpy variable declares, its own or its declared type's (None if none)."""
    return var.unit or getattr(var.declaredType, "unit", None) or None


def unit_conversion(declared: str, expected: str,
                    definitions: dict[str, UnitDef] | None = None) -> tuple[float, float]:
    """``(scale, offset)`` with ``value_expected = scale * value_declared + offset``.

    Parameters
    ----------
    declared : str
        The FMU's unit, defined in ``definitions`` (:func:`fmu_unit_definitions`) or
        known by name (:data:`KNOWN_UNITS`).
    expected : str
        The unit the model exchanges (a name in :data:`KNOWN_UNITS`, or in
        ``definitions``).

    Raises
    ------
    ParameterError
        The declared unit is unknown, or the two are of different dimensions (the
        message says both).
    """
    if normalize(declared) == normalize(expected):
        return 1.0, 0.0
    defs = definitions or {}

    d = defs.get(declared) or KNOWN_UNITS.get(normalize(declared))
    e = KNOWN_UNITS.get(normalize(expected)) or defs.get(expected)
    if e is None:
        raise ParameterError(f"`expected` must be a unit of {sorted(KNOWN_UNITS)} or of the "
                             f"FMU's UnitDefinitions; got {expected!r}.")
    if d is None:
        raise ParameterError(f"{declared!r} has no BaseUnit in the FMU's UnitDefinitions and "
                             f"is none of the units known by name ({', '.join(KNOWN_UNITS)})")
    if d.exponents != e.exponents:
        raise ParameterError(f"{declared!r} is {d.dimension()} and {expected!r} is "
                             f"{e.dimension()}: no conversion exists")
    return d.factor / e.factor, (d.offset - e.offset) / e.factor
