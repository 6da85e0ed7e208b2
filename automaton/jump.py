"""A jump of the hybrid time domain: one discrete transition of a hybrid automaton, as
a trace records it (:class:`~automaton.trace.Trace` re-exports it)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

__all__ = ["Event", "Jump", "event_dict", "jump_dict"]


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


@dataclass(frozen=True)
class Event:
    """One instant at which blocks with events of their own (FMI 3 co-simulation FMUs in
    Event Mode, see :class:`~automaton.protocols.Eventful`) went through their event mode,
    as a :class:`~automaton.master.Master` with ``event_location=True`` records it.

    ``pre`` and ``post`` hold every recorded signal (and ``<automaton>.mode`` /
    ``<automaton>.j`` of each hybrid automaton) just before the instant and after it, at
    the same time ``t``: the two ends of the superdense instant, ``rounds`` superdense
    steps apart (the event iterations). ``sample`` is the index of the first regular
    sample of the trace recorded after the instant (:meth:`Trace.superdense` puts the
    two rows before it)."""

    t: float                      #: time of the instant
    sample: int                   #: index of the first regular sample after it
    blocks: tuple[str, ...]       #: the blocks that entered their event mode
    causes: tuple[str, ...]       #: why, one per block
    rounds: int                   #: superdense steps (event iterations) taken
    pre: dict[str, np.ndarray] = field(default_factory=dict, compare=False)
    post: dict[str, np.ndarray] = field(default_factory=dict, compare=False)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Event:
        return cls(float(d["t"]), int(d["sample"]), tuple(d["blocks"]), tuple(d["causes"]),
                   int(d["rounds"]), {k: np.asarray(v) for k, v in d["pre"].items()},
                   {k: np.asarray(v) for k, v in d["post"].items()})


def event_dict(event: Event) -> dict[str, Any]:
    """An :class:`Event` as plain JSON data (arrays as lists)."""
    return {"t": event.t, "sample": event.sample, "blocks": list(event.blocks),
            "causes": list(event.causes), "rounds": event.rounds,
            "pre": {k: np.asarray(v).tolist() for k, v in event.pre.items()},
            "post": {k: np.asarray(v).tolist() for k, v in event.post.items()}}
