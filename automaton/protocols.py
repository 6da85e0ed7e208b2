"""What the master asks of blocks beyond :class:`~automaton.block.Block`, declared.

The master records a mode per sample for every :class:`Modal` block (a
:class:`~automaton.hybrid.HybridAutomaton`, a :class:`~automaton.family.HybridFamily`, or
a user's own), and locates guard crossings inside the step for every :class:`Located` one
when it runs with ``event_location=True``. They are structural protocols: a block is
modal or located by having these members, whatever its base class.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

__all__ = ["Modal", "Located"]


@runtime_checkable
class Modal(Protocol):
    """A block with discrete modes that the trace records per sample.

    ``mode_index`` and ``jump_count`` are an int (one automaton) or an int array (one
    per instance); ``jumps`` lists the :class:`~automaton.trace.Jump` records.
    """

    name: str
    mode_names: list[str]
    mode_index: Any
    jump_count: Any
    jumps: list


@runtime_checkable
class Located(Modal, Protocol):
    """A modal block whose guard crossings the master may locate inside the step.

    While a Master with ``event_location=True`` runs it, ``master_locates`` is True: the
    block then leaves its jumps to the master (which brackets the crossing of ``phi`` on
    the rolled-back step and calls ``fire``); the master sets it back to False when the
    run ends, so the block is left as the master found it.
    """

    semantics: str
    master_locates: bool

    def armed_phis(self, t: float) -> list[tuple[int, float]]:
        """``(edge index, phi)`` of the edges that can fire now."""
        ...

    def phi(self, i: int, t: float) -> float:
        """The signed guard of edge ``i`` at ``t`` (a crossing is ``phi`` passing 0 upward)."""
        ...

    def fire(self, i: int, t: float) -> None:
        """Take edge ``i`` at the located time ``t``."""
        ...
