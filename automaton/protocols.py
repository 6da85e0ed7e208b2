"""What the master asks of blocks beyond :class:`~automaton.block.Block`, declared.

The master records a mode per sample for every :class:`Modal` block (a
:class:`~automaton.hybrid.HybridAutomaton`, a :class:`~automaton.family.HybridFamily`, or
a user's own), and locates guard crossings inside the step for every :class:`Located` one
when it runs with ``event_location=True``. They are structural protocols: a block is
modal or located by having these members, whatever its base class.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

__all__ = ["Continuous", "Initializable", "Modal", "Located"]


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


@runtime_checkable
class Initializable(Protocol):
    """A block initialised in two phases, as FMI defines it (an FMU): the master calls
    ``enter_initialization(t0)`` on every such block (start values set, initialisation
    mode entered), sets their connected inputs from their sources' values at ``t0`` in
    dependency order, computing outputs with ``initial_output(t0)`` and iterating the
    loops among them, then calls ``exit_initialization()`` on all of them.
    ``initial_feedthrough``: whether an output depends on an input during
    initialisation (an FMU's initial unknowns). ``two_phase`` False: the block cannot
    (an FMI 1.0 slave) and is initialised with ``initialize(t0)``."""

    name: str
    two_phase: bool
    initial_feedthrough: bool

    def enter_initialization(self, t0: float) -> None:
        """Instantiate, set the start values and enter initialisation mode."""
        ...

    def initial_output(self, t: float) -> None:
        """The outputs in initialisation mode from the current inputs."""
        ...

    def exit_initialization(self) -> None:
        """Leave initialisation mode: the block is ready to step."""
        ...


@runtime_checkable
class Continuous(Protocol):
    """A block whose continuous state another solver may integrate (a model-exchange FMU,
    an :class:`~automaton.blocks.ODEBlock`): a strongly coupled
    :class:`~automaton.subsystem.Subsystem` integrates the states of all its blocks as
    one ODE, evaluating the connections at every right-hand side.

    ``set_continuous(t, x)`` puts the block at time ``t`` and state ``x``;
    ``state_derivatives()`` is ``dx/dt`` there from the inputs set now;
    ``event_indicators()`` the functions whose sign changes are state events,
    ``next_event_time()`` the next time event (``inf``: none), ``handle_event(t)``
    enters event mode and iterates the discrete states, ``resume(t)`` returns to
    continuous time after every block of the system handled the event."""

    name: str
    n_states: int
    n_indicators: int

    def continuous_states(self) -> Any:
        ...

    def set_continuous(self, t: float, x: Any) -> None:
        ...

    def state_derivatives(self) -> Any:
        ...

    def event_indicators(self) -> Any:
        ...

    def next_event_time(self) -> float:
        ...

    def handle_event(self, t: float) -> None:
        ...

    def resume(self, t: float) -> None:
        ...
