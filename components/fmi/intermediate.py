"""FMI 3.0 intermediate update for the co-simulation FMU block
(:class:`~components.fmi.block.FMUBlock`): the ``fmi3IntermediateUpdateCallback`` an FMU
that declares ``providesIntermediateUpdate`` calls from inside ``fmi3DoStep``.

The callback is given at instantiation where the FMU provides it (``intermediate_update``,
default: the modelDescription's ``providesIntermediateUpdate``); an FMU that does not
provide it, or a block built with ``intermediate_update=False``, gets none (fmpy passes
NULL), and its steps are what they were. With the callback:

- every call's ``intermediateUpdateTime`` is appended to ``block.intermediate_times``
  (every call the FMU made, those of steps the master later rolled back included);
- where ``intermediateVariableGetAllowed`` is true, the FMU's output variables declared
  ``intermediateUpdate="true"`` (the ``requiredIntermediateVariables`` the block passes
  at instantiation) are read there and handed to the block's ``on_intermediate`` hook as
  ``hook(t, {name: float array})`` (an empty mapping when the FMU allows no get). The hook
  observes; what it returns is ignored. Inputs are never set in the callback
  (``intermediateVariableSetRequested`` is declined: the inputs of the step hold);
- where ``canReturnEarly`` is true (the FMU was instantiated with ``earlyReturnAllowed``,
  that is with Event Mode) and the master has set ``block.return_by`` to a time inside the
  step, the block answers ``earlyReturnRequested`` with ``earlyReturnTime = return_by``
  (or the callback's own time, when ``return_by`` has passed): the FMU integrates up to it
  and returns early there. ``block.early_returns`` lists ``(time asked, time reached)``.

Who sets ``return_by``: a :class:`~automaton.master.Master` with ``event_location=True``
(:mod:`automaton.superdense`), to the earliest event another block of the diagram has
returned at in the same pass (an FMU's early return at an impact, a state event, ...): an
FMU stepped after it ends its own step there, so it is neither rolled back nor stepped a
second time. An exception raised in the callback (the hook's, a failed read) cannot cross
the FMU's C frames: it is kept and raised when ``fmi3DoStep`` has returned.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from hycosim.automaton.exceptions import FMUError, ParameterError

from .clocks import description_root

if TYPE_CHECKING:
    from .ports import _FMUHost
else:
    _FMUHost = object

__all__ = ["FMUIntermediate", "read_intermediate"]


def read_intermediate(path: str | Path) -> frozenset[str]:
    """The names of the variables an FMI 3.0 modelDescription declares
    ``intermediateUpdate="true"`` (fmpy does not read the attribute)."""
    root = description_root(path)
    variables = root.find("ModelVariables")
    if variables is None:
        return frozenset()
    return frozenset(el.get("name") for el in variables
                     if el.get("intermediateUpdate", "false") in ("true", "1"))


class FMUIntermediate(_FMUHost):
    """Mixin of the co-simulation FMU block: the intermediate-update callback (see the
    module docstring). Expects the block's ``md``, ``fmi``, ``_vars``, ``path``,
    ``early_return`` and the instance's ``variables_reader``."""

    intermediate_update = False
    #: the time the master asks the FMU to return at from its current step (``inf``: none)
    return_by = math.inf

    def _intermediate_setup(self, want: Any, hook: Any) -> None:
        """Resolve ``intermediate_update`` and check ``on_intermediate``."""
        if want is not None and not isinstance(want, bool):
            raise ParameterError(f"`intermediate_update` must be True, False or None; got "
                                 f"{want!r}.")
        caps = self.md.coSimulation if self._interface == "cs" else None
        has = self.fmi == 3 and bool(getattr(caps, "providesIntermediateUpdate", False))
        if want is None:
            want = has
        elif want and not has:
            what = "model exchange" if self._interface != "cs" else \
                f"FMI {self.md.fmiVersion} co-simulation"
            raise ParameterError(f"`intermediate_update`: the FMU {self.path.name!r} does not "
                                 f"declare providesIntermediateUpdate (an FMI 3.0 "
                                 f"co-simulation capability; this is {what}); got "
                                 f"intermediate_update=True.")
        if hook is not None and not callable(hook):
            raise ParameterError(f"`on_intermediate` must be a callable hook(t, values) or "
                                 f"None; got {type(hook).__name__}.")
        if hook is not None and not want:
            raise ParameterError(f"`on_intermediate` needs the intermediate-update callback, "
                                 f"which the FMU {self.path.name!r} is not given "
                                 f"(intermediate_update is off or not provided).")
        self.intermediate_update = bool(want)
        self.on_intermediate: Callable[[float, dict[str, np.ndarray]], Any] | None = hook
        marked = read_intermediate(self.path) if self.intermediate_update else frozenset()
        #: the output variables readable in the callback (requiredIntermediateVariables)
        self.intermediate_variables: list[str] = [
            v.name for v in self.md.modelVariables
            if v.name in marked and v.causality == "output" and v.type not in
            ("String", "Binary", "Clock") and not getattr(v, "clocks", None)]
        self._iu_reset()

    def _iu_reset(self) -> None:
        """A new instance: no calls yet."""
        self.intermediate_times: list[float] = []
        self.early_returns: list[tuple[float, float]] = []
        self._iu_reader: Callable[[], dict[str, np.ndarray]] | None = None
        self._iu_error: BaseException | None = None
        self._iu_asked: float | None = None

    def _intermediate_args(self) -> dict[str, Any]:
        """fmpy's ``instantiate`` keywords: the callback and the variables it may read, or
        nothing (fmpy passes NULL)."""
        self._iu_reset()
        if not self.intermediate_update:
            return {}
        return {"intermediateUpdate": self._intermediate,
                "requiredIntermediateVariables": [self._vars[n].valueReference
                                                  for n in self.intermediate_variables]}

    def _intermediate(self, env, t, set_requested, get_allowed, finished, can_return,
                      requested, when) -> None:
        """fmi3IntermediateUpdateCallback (called by the FMU inside fmi3DoStep)."""
        if self._iu_error is not None:
            return
        try:
            t = float(t)
            self.intermediate_times.append(t)
            if self.on_intermediate is not None:
                values: dict[str, np.ndarray] = {}
                if get_allowed and self.intermediate_variables:
                    if self._iu_reader is None:
                        self._iu_reader = self.variables_reader(self.intermediate_variables)
                    values = self._iu_reader()
                self.on_intermediate(t, values)
            r = self.return_by
            if can_return and self.early_return and math.isfinite(r):
                requested[0] = True
                when[0] = max(r, t)
                self._iu_asked = r
        except BaseException as exc:  # noqa: BLE001 - it cannot cross the FMU's C frames
            self._iu_error = exc

    def _intermediate_done(self, t_last: float) -> None:
        """After ``fmi3DoStep``: raise what the callback could not, note an early return
        the block asked for."""
        err, self._iu_error = self._iu_error, None
        asked, self._iu_asked = self._iu_asked, None
        if err is not None:
            self._fail("the intermediate-update callback failed")
            raise FMUError(f"FMU block {self.name!r} ({self.path.name}): the "
                           f"intermediate-update callback failed: {type(err).__name__}: "
                           f"{err}", function="fmi3IntermediateUpdateCallback",
                           status="Error", log=self.log) from err
        if asked is not None:
            self.early_returns.append((float(asked), float(t_last)))
