"""The Block protocol: the unit of co-simulation.

A block is FMI-co-simulation-like. It has named, sized input and output ports
(``self.u`` and ``self.y``, dicts of 1-D float arrays), and the master drives
it through two calls per communication point ``t_k``:

``output(t)``
    Set ``self.y`` for time ``t`` from the block's state and, if the block
    declares ``feedthrough``, from its inputs ``self.u`` at ``t``.
``do_step(t, h)``
    Advance the state from ``t`` to ``t + h`` with the inputs held (zero-order
    hold over the step, as in FMI co-simulation).

Blocks must not modify the arrays in ``self.u`` (they belong to the upstream
block). Outputs are set in ``output()`` only, never in ``do_step()`` (so every
block that steps at ``t_k`` sees its inputs at ``t_k``); a block may assign new
arrays to ``self.y[...]`` or write into them in place, so an input array is valid
until the upstream block's next ``output``: a block that keeps an input beyond
that copies it. ``get_state()``/``set_state()``
are optional; a block that implements them can be rolled back (``supports_rollback``).

A block with a ``period`` is sampled: the master calls it only at
``t0 + k*period`` and ``h`` is then its period; its outputs hold in between.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .exceptions import ParameterError
from .validate import positive_float

__all__ = ["Block", "native_methods_intact", "port_shape"]

PortSpec = int | tuple[int, ...]


def port_shape(spec: PortSpec) -> tuple[int, ...]:
    """The array shape of a port declared as ``n`` (a vector) or as a shape tuple."""
    return (spec,) if isinstance(spec, int) else spec


class Block:
    """Base class of every co-simulated block.

    Parameters
    ----------
    name : str
        Unique name of the block inside a diagram (no dots).
    inputs, outputs : mapping of str to int or tuple of int
        Port names (any non-empty str, dots included: a diagram reads
        ``"block.port"`` up to the first dot as the block) and their sizes (an
        int n >= 1 for a vector) or shapes (a tuple of ints >= 1, e.g. ``(N, 3)``
        for N instances of a 3-vector).
    feedthrough : bool
        Whether the outputs at ``t`` depend on the inputs at ``t``. This
        decides the evaluation order of the diagram and its algebraic loops.
    period : float, optional
        Sample period of a discrete block; must be an integer multiple of the
        master's step. ``None`` means every macro step.
    """

    #: True when ``output`` is a pure function of ``t`` and the inputs and ``do_step`` does
    #: nothing: such a block needs no rollback for the master's event location.
    stateless: bool = False
    #: Input ports that may stay unconnected: they keep the value the block put in
    #: ``self.u`` (e.g. an FMU input's start value).
    optional_inputs: frozenset[str] = frozenset()
    #: Ports that carry clock ticks (activations, not values) as the number of ticks so
    #: far: a clock output connects only to a clock input, and an input clock ticks when
    #: that number changes (an FMU's Clocks, a hybrid automaton's ``ticks``).
    clock_inputs: frozenset[str] = frozenset()
    clock_outputs: frozenset[str] = frozenset()
    #: The Python methods a :meth:`native_plan` stands for: a native step runs the plan's
    #: kernels instead of them, so a subclass, a class patch or an instance attribute that
    #: replaces one of them after the class that defines ``native_plan`` keeps the block
    #: in Python (:func:`native_methods_intact`).
    native_replaces: tuple[str, ...] = ("output", "do_step")
    #: Per class that defines ``native_plan``: the methods of ``native_replaces`` as that
    #: class was created with them (set by ``__init_subclass__``).
    _native_methods: dict[str, Any] | None = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "native_plan" in vars(cls):
            cls._native_methods = {m: getattr(cls, m) for m in cls.native_replaces}

    def __init__(self, name: str, inputs: Mapping[str, PortSpec] | None = None,
                 outputs: Mapping[str, PortSpec] | None = None, *, feedthrough: bool = False,
                 period: float | None = None):
        if not isinstance(name, str) or not name or "." in name:
            raise ParameterError(f"`name` must be a non-empty str without dots; got {name!r}.")
        self.name = name
        self.inputs: dict[str, PortSpec] = self._ports("inputs", inputs or {})
        self.outputs: dict[str, PortSpec] = self._ports("outputs", outputs or {})
        self.feedthrough = bool(feedthrough)
        self.period = None if period is None else positive_float("period", period)
        self.u: dict[str, np.ndarray] = {p: np.zeros(n) for p, n in self.inputs.items()}
        self.y: dict[str, np.ndarray] = {p: np.zeros(n) for p, n in self.outputs.items()}

    @staticmethod
    def _ports(kind: str, ports: Mapping[str, PortSpec]) -> dict[str, PortSpec]:
        def dim(d) -> bool:
            return not isinstance(d, bool) and isinstance(d, (int, np.integer)) and bool(d >= 1)

        out: dict[str, PortSpec] = {}
        for p, n in ports.items():
            if not isinstance(p, str) or not p:
                raise ParameterError(f"`{kind}` port names must be non-empty str; got {p!r}.")
            if isinstance(n, tuple) and n and all(dim(d) for d in n):
                out[p] = tuple(int(d) for d in n)
            elif not isinstance(n, tuple) and dim(n):
                out[p] = int(n)
            else:
                raise ParameterError(f"`{kind}` port {p!r} must have a positive int size or a "
                                     f"shape tuple of positive ints; got {n!r}.")
        return out

    # -- the protocol -----------------------------------------------------------------------
    def initialize(self, t0: float) -> None:
        """Called once by the master before the first step."""

    def output(self, t: float) -> None:
        """Compute ``self.y`` at time ``t`` (default: outputs hold)."""

    def do_step(self, t: float, h: float) -> None:
        """Advance from ``t`` to ``t + h`` (default: nothing to advance)."""

    def get_state(self) -> Any:
        """Return an opaque copy of the internal state (for rollback)."""
        raise NotImplementedError(f"block {self.name!r} does not support get_state()")

    def set_state(self, state: Any) -> None:
        """Restore a state returned by :meth:`get_state`."""
        raise NotImplementedError(f"block {self.name!r} does not support set_state()")

    def close(self) -> None:
        """Release resources (FMU instances, files)."""

    def native_plan(self, h: float) -> Any:
        """The block's part in a native macro step (:class:`automaton.chain.Plan`) for
        steps of ``h``, built on its state now (after the run's first step), or None:
        the block runs in Python (the default; a block with compiled kernels may give
        one, see :mod:`automaton.chain`)."""
        return None

    @property
    def supports_rollback(self) -> bool:
        """True when the block overrides ``get_state`` and ``set_state``."""
        cls = type(self)
        return cls.get_state is not Block.get_state and cls.set_state is not Block.set_state

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.name!r}, inputs={self.inputs}, "
                f"outputs={self.outputs})")


def native_methods_intact(block: Block) -> bool:
    """Whether the Python methods ``block``'s :meth:`~Block.native_plan` stands for
    (``native_replaces``) are those of the class that defines it: not replaced since by a
    subclass, a patch of a class, or an attribute of the instance. Where one is, a native
    step would bypass it, so the master steps the block in Python."""
    cls = type(block)
    owner = next((k for k in cls.__mro__ if "native_plan" in vars(k)), Block)
    if owner is Block:
        return True  # no plan of its own: Block.native_plan gives None
    recorded = vars(owner).get("_native_methods")
    if recorded is None:  # native_plan set on the class after it was made
        return False
    inst = vars(block) if hasattr(block, "__dict__") else {}
    return all(m not in inst and getattr(cls, m, None) is f for m, f in recorded.items())
