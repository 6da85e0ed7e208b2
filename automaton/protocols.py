"""What the master asks of blocks beyond :class:`~automaton.block.Block`, declared.

The master records a mode per sample for every :class:`Modal` block (a
:class:`~automaton.hybrid.HybridAutomaton`, a :class:`~automaton.family.HybridFamily`, or
a user's own), and locates guard crossings inside the step for every :class:`Located` one
when it runs with ``event_location=True``. They are structural protocols: a block is
modal or located by having these members, whatever its base class.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

__all__ = ["Continuous", "Eventful", "Initializable", "Modal", "Located"]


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


@runtime_checkable
class Eventful(Protocol):
    """A block with events of its own that it handles in an event mode, as FMI 3.0
    co-simulation defines it (an FMU instantiated with ``eventModeUsed``): its
    ``do_step`` may end before ``t + h`` at an event (``step_reached()``), it announces
    time events (``next_event_time()``), and it takes part in the master's event
    iteration at an instant ``t``.

    ``event_mode`` says whether the block runs so (a block may have the members and not
    use them); a :class:`~automaton.master.Master` with ``event_location=True`` sets
    ``master_events`` for its run and then ends the macro step of the whole diagram at
    the block's events (without it the block handles them inside its own step, its
    inputs held). At an instant the master calls ``enter_event(t)`` on every block that
    ``wants_event(t)``, then repeats rounds of ``event_output(t)`` (inputs set, outputs
    and output clocks read, in the evaluation order, with the other blocks' outputs)
    and ``event_update(t)`` (one superdense step: True when another is needed) until no
    block needs one and no other block's inputs call for its event mode, then
    ``exit_event(t)``."""

    name: str
    event_mode: bool
    master_events: bool

    def next_event_time(self) -> float:
        """The absolute time of the block's next time event (``inf``: none known)."""
        ...

    def step_reached(self) -> float:
        """The time the last ``do_step`` reached (before ``t + h`` on an early return)."""
        ...

    def wants_event(self, t: float) -> bool:
        """Whether the block needs its event mode at ``t`` (its inputs set)."""
        ...

    def event_cause(self, t: float) -> str:
        """Why the block wants its event mode at ``t``, in a few words."""
        ...

    def enter_event(self, t: float) -> None:
        ...

    def event_output(self, t: float) -> None:
        ...

    def event_update(self, t: float) -> bool:
        ...

    def exit_event(self, t: float) -> None:
        ...
