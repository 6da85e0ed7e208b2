"""The project's exception hierarchy.

Every exception hycosim raises on purpose derives from :class:`HycosimError`
and from the built-in exception a caller would expect (``ValueError`` for bad
input, ``RuntimeError`` for a run that fails), so ``except ValueError`` keeps
working for code that does not know hycosim.
"""

from __future__ import annotations

from typing import Any, Iterable

__all__ = [
    "HycosimError",
    "ParameterError",
    "ShapeError",
    "WiringError",
    "AlgebraicLoopError",
    "SimulationError",
    "ZenoError",
    "FMUError",
    "KernelError",
    "SimulationTerminated",
    "did_you_mean",
]


class HycosimError(Exception):
    """Base class of every error raised by hycosim."""


class ParameterError(HycosimError, ValueError):
    """A parameter is out of its allowed range or of the wrong type."""


class ShapeError(ParameterError):
    """An array has the wrong shape; the message says expected and found."""


class WiringError(HycosimError, ValueError):
    """A diagram is wired wrongly: unknown port, size mismatch, unconnected input."""


class AlgebraicLoopError(WiringError):
    """The direct-feedthrough connections of a diagram form a cycle.

    Attributes
    ----------
    cycle : list of str
        The names of the blocks on the cycle, in order.
    """

    def __init__(self, message: str, cycle: list[str]):
        super().__init__(message)
        self.cycle = cycle


class SimulationError(HycosimError, RuntimeError):
    """A run failed part-way.

    Attributes
    ----------
    t : float or None
        Simulation time of the failing step.
    block : str or None
        Name of the block that failed.
    port : str or None
        The output port at fault, when the failure is tied to one.
    index : tuple of int or None
        Where in that port's array the fault is (e.g. the instance row of a fleet).
    trace : automaton.trace.Trace or None
        The trace recorded up to (not including) the failing step.
    """

    def __init__(self, message: str, *, t: float | None = None, block: str | None = None,
                 trace: Any = None, port: str | None = None,
                 index: tuple[int, ...] | None = None):
        super().__init__(message)
        self.t = t
        self.block = block
        self.port = port
        self.index = index
        self.trace = trace


class ZenoError(SimulationError):
    """Too many discrete jumps at one instant (a Zeno or chattering execution)."""


class FMUError(HycosimError, RuntimeError):
    """An FMU failed: carries the FMI function, its status and the FMU's log.

    Attributes
    ----------
    function : str
        The FMI function that returned the bad status (e.g. ``fmi2DoStep``).
    status : str
        The FMI status name (``Error``, ``Fatal``, ``Discard``...).
    log : list of str
        The messages the FMU logged before the failure.
    """

    def __init__(self, message: str, *, function: str = "", status: str = "",
                 log: Iterable[str] = ()):
        self.function = function
        self.status = status
        self.log = list(log)
        text = message
        if function:
            text += f" [{function} returned {status}]"
        if self.log:
            text += "\nFMU log:\n  " + "\n  ".join(self.log[-20:])
        super().__init__(text)


class KernelError(HycosimError, RuntimeError):
    """A compiled kernel refused its arguments (a code below its signature's results):
    a caller passed sizes past the kernel's buffers, which the block should have checked
    before choosing the compiled path."""


class SimulationTerminated(HycosimError):
    """A block asks to end the run (e.g. an FMU requested termination): not a
    failure. The master stops at the last communication point before ``t``,
    keeps the trace and writes ``trace.meta["end"]``.

    Attributes
    ----------
    t : float
        The time at which the block stopped.
    block : str
        The block that asked.
    reason : str
    """

    def __init__(self, message: str, *, t: float, block: str, reason: str):
        super().__init__(message)
        self.t = t
        self.block = block
        self.reason = reason


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """Return ``" (did you mean 'x'?)"`` for the closest choice, or ``""``."""
    import difflib  # only on the error path: not loaded by every run

    choices = list(choices)
    close = difflib.get_close_matches(name, choices, n=1)
    if not close:  # names that differ only in punctuation: "f_u_1" for "f.u[1]"
        def bare(s: str) -> str:
            return "".join(c for c in s.lower() if c.isalnum())

        close = [c for c in choices if bare(c) == bare(name)][:1]
    return f" (did you mean {close[0]!r}?)" if close else ""
