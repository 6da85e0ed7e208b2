"""FMI 3.0 Clocks as a modelDescription declares them, and the schedule of the
time-based input Clocks an importer activates.

fmpy reads a Clock's ``intervalVariability`` but not its timing, so the Clock elements'
own attributes (``intervalDecimal``, ``shiftDecimal``, ``priority``,
``canBeDeactivated``) are read here from the archive's ``modelDescription.xml``.

Kinds (FMI 3.0, "Clock types"): a *time-based* Clock ticks at times the FMU defines -
periodic (``constant``, ``fixed``, ``tunable``: the first tick ``t_start + shift``,
then every ``interval``), ``changing`` (each next interval known right after a tick) or
``countdown`` (each next interval known when the FMU says so, qualified
``fmi3IntervalChanged``, relative to the event mode it is read in); the importer
activates a time-based input Clock at those times. A *triggered* input Clock ticks when
the importer says (here: when the clock port wired to it ticks); a triggered output
Clock ticks when the FMU says (``fmi3GetClock`` in event mode).
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

from hycosim.automaton.exceptions import FMUError

__all__ = ["PERIODIC", "TIME_BASED", "ClockInfo", "Schedule", "read_clocks"]

#: intervalVariability of the periodic Clocks and of all time-based ones
PERIODIC = ("constant", "fixed", "tunable")
TIME_BASED = (*PERIODIC, "changing", "countdown")


@dataclass(frozen=True)
class ClockInfo:
    """One Clock variable: name, value reference, causality ('input', 'output',
    'local'), intervalVariability, and the timing the modelDescription gives."""

    name: str
    vr: int
    causality: str
    variability: str
    interval: float | None = None
    shift: float | None = None
    priority: int | None = None
    can_be_deactivated: bool = False

    @property
    def time_based(self) -> bool:
        return self.variability in TIME_BASED

    @property
    def periodic(self) -> bool:
        return self.variability in PERIODIC


def description_root(path: str | Path):
    """The root element of the FMU ``path``'s modelDescription.xml, for the FMI 3.0
    attributes fmpy does not read (no entities, no network); FMUError if it cannot be read."""
    from lxml import etree

    try:
        with zipfile.ZipFile(path) as z:
            text = z.read("modelDescription.xml")
        return etree.fromstring(text, etree.XMLParser(resolve_entities=False,
                                                      no_network=True))
    except Exception as exc:  # noqa: BLE001 - read_description read it already
        raise FMUError(f"{str(path)!r}: the modelDescription cannot be read: {exc}") from None


def read_clocks(path: str | Path) -> dict[str, ClockInfo]:
    """The Clock variables of the FMI 3.0 FMU ``path`` by name (none for FMI 1.0/2.0)."""
    root = description_root(path)
    variables = root.find("ModelVariables")
    out: dict[str, ClockInfo] = {}
    if root.get("fmiVersion", "").split(".")[0] != "3" or variables is None:
        return out
    for el in variables:
        if el.tag != "Clock":
            continue
        name = el.get("name")
        try:
            out[name] = ClockInfo(
                name, int(el.get("valueReference")), el.get("causality", "local"),
                el.get("intervalVariability", "triggered"),
                _float(el.get("intervalDecimal")), _float(el.get("shiftDecimal")),
                None if el.get("priority") is None else int(el.get("priority")),
                el.get("canBeDeactivated", "false") in ("true", "1"))
        except (TypeError, ValueError) as exc:
            raise FMUError(f"{str(path)!r}: the Clock {name!r} has a bad attribute: "
                           f"{exc}") from None
    return out


def _float(x: str | None) -> float | None:
    return None if x is None else float(x)


class Schedule:
    """The next ticks of an FMU's time-based input Clocks: a periodic Clock's ``k``-th
    tick at ``t_start + shift + k interval`` (computed, never accumulated), a changing
    or countdown Clock's at the time an interval was announced plus that interval."""

    def __init__(self, clocks: list[ClockInfo]):
        self.clocks = clocks
        self.start = 0.0
        self.interval: dict[str, float] = {}
        self.shift: dict[str, float] = {}
        self.index: dict[str, int] = {}
        self.next: dict[str, float] = {}

    def reset(self, t_start: float) -> None:
        self.start = float(t_start)
        self.interval, self.shift, self.index, self.next = {}, {}, {}, {}

    def periodic(self, c: ClockInfo, interval: float, shift: float) -> None:
        if not interval > 0.0:
            raise FMUError(f"the periodic Clock {c.name!r} has the interval {interval!r}; "
                           f"it must be positive.")
        self.interval[c.name], self.shift[c.name], self.index[c.name] = interval, shift, 0
        self.next[c.name] = self.start + shift

    def announce(self, c: ClockInfo, t: float, interval: float) -> None:
        """A changing or countdown Clock's next interval, announced at ``t``."""
        if interval < 0.0:
            raise FMUError(f"the Clock {c.name!r} announced the interval {interval!r} at "
                           f"t = {t:.9g} s; it must not be negative.")
        self.next[c.name] = t + interval

    def ticked(self, c: ClockInfo) -> None:
        """``c`` ticked at its scheduled time: its next tick."""
        if c.periodic:
            self.index[c.name] += 1
            self.next[c.name] = (self.start + self.shift[c.name]
                                 + self.index[c.name] * self.interval[c.name])
        else:
            self.next.pop(c.name, None)  # until the FMU announces the next interval

    def due(self, t: float, tol: float) -> list[ClockInfo]:
        return [c for c in self.clocks if self.next.get(c.name, float("inf")) <= t + tol]

    def first(self) -> float:
        return min(self.next.values(), default=float("inf"))

    def get_state(self):
        return dict(self.index), dict(self.next)

    def set_state(self, state) -> None:
        index, nxt = state
        self.index, self.next = dict(index), dict(nxt)
