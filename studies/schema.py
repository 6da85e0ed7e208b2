"""The scenario schema's rule vocabulary: a key's default, range checks, unit and doc in
one place (:func:`rule`, :func:`key`), shared by :mod:`studies.scenario`'s sections and
the controller architectures' settings tables (:mod:`studies.controllers`)."""

from __future__ import annotations

from dataclasses import field
from typing import Any, Callable

__all__ = ["Check", "at_least_one", "key", "nonnegative", "one_of", "positive", "rule",
           "section", "three", "three_positive", "unit_interval"]


# -- the rule vocabulary --------------------------------------------------------------------
class Check:
    """One range rule of a field: ``test(value)`` true when it holds; the message is
    "scenario key `KEY` must PHRASE; got VALUE." (with a close-match hint for choices).
    (A plain class: one dataclass fewer to build at import.)"""

    __slots__ = ("phrase", "test", "allowed")

    def __init__(self, phrase: str, test: Callable[[Any], bool], allowed: tuple = ()):
        self.phrase, self.test, self.allowed = phrase, test, allowed

    def __repr__(self) -> str:
        return f"Check({self.phrase!r})"


def _min(v) -> float:
    return min(v if isinstance(v, (list, tuple)) else [v], default=0.0)


positive = Check("be > 0", lambda v: v > 0)
nonnegative = Check("be >= 0", lambda v: _min(v) >= 0)
at_least_one = Check("be >= 1", lambda v: v >= 1)
unit_interval = Check("be in (0, 1]", lambda v: 0.0 < v <= 1.0)
three = Check("have 3 numbers", lambda v: len(v) == 3)
three_positive = Check("be 3 numbers > 0", lambda v: len(v) == 3 and min(v) > 0)


def one_of(*allowed) -> Check:
    """The value must be one of ``allowed``."""
    return Check(f"be one of {allowed}", lambda v: v in allowed, allowed)


def rule(*checks: Check, doc: str, unit: str = "", runs: bool = True) -> dict[str, Any]:
    """A field's metadata: its range ``checks`` (applied in order), its one-line ``doc``,
    its ``unit``; ``runs=False`` for a key that does not change what a run computes
    (left out of a sweep's run key)."""
    return {"checks": checks, "doc": doc, "unit": unit, "runs": runs}


def key(default, *checks: Check, doc: str, unit: str = "", runs: bool = True):
    """A scenario key: ``field`` with a default and its :func:`rule` (a tuple default
    stands for a TOML array, a dict for a table)."""
    meta = rule(*checks, doc=doc, unit=unit, runs=runs)
    if isinstance(default, dict):
        return field(default_factory=lambda: dict(default), metadata=meta)
    return field(default=default, metadata=meta)


def section(cls, doc: str, optional: bool = False):
    """A ``[section]`` of the scenario. ``optional``: a section added after run folders
    and run keys existed, which the dump and a sweep's run key hold only when it differs
    from its defaults (so a run folder that leaves it alone still loads in an older
    hycosim, and the run keys of sweeps that leave it alone stay as they were)."""
    return field(default_factory=cls,
                 metadata={"section": cls, "doc": doc, "optional": optional})
