"""A jump of the hybrid time domain: one discrete transition of a hybrid automaton, as
a trace records it (:class:`~automaton.trace.Trace` re-exports it)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

__all__ = ["Jump", "jump_dict"]


@dataclass(frozen=True)
class Jump:
    """One discrete transition of a hybrid automaton.

    ``guard`` is the signed distance past the edge's threshold when it was taken,
    ``phi = direction * g - hysteresis`` with ``g`` the guard value before the reset:
    positive for a jump on a guard (an edge fires only where ``phi > 0``; a located
    event's ``phi`` is small, the event being put just on its right side), ``0.0`` for a
    timed edge. A :class:`~automaton.hybrid.HybridAutomaton` and each instance of a
    :class:`~automaton.family.HybridFamily` record the same value
    (:meth:`automaton.firing.Firing.record`). Traces written before this convention hold
    ``direction * g`` (single automata) or ``g`` (families) here.
    """

    block: str      #: the automaton's block name
    t: float        #: time of the jump
    j: int          #: jump counter after the jump
    edge: str       #: edge name
    source: str     #: mode left
    target: str     #: mode entered
    guard: float    #: ``direction * g - hysteresis`` at the jump (0.0: a timed edge)
    instance: int | None = None  #: the instance of a :class:`~automaton.family.HybridFamily`


_JUMP_FIELDS = tuple(f.name for f in fields(Jump))


def jump_dict(jump: Jump) -> dict[str, Any]:
    """``dataclasses.asdict(jump)`` without its deep copies (every field is a scalar): a
    trace's header is written with one per jump."""
    return {f: getattr(jump, f) for f in _JUMP_FIELDS}
