"""python-control models as the discrete matrices the control blocks are designed on.

A design here (an MPC, an observer, a Kalman filter) runs at one sample time: a discrete
``control.StateSpace`` gives its matrices and its ``dt``; a continuous one is discretised
with the ``dt`` the caller gives, by zero-order hold (the input is held over a sample, as
the master holds it over a step, so the discretisation is exact for the sampled loop).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.validate import positive_float

__all__ = ["DiscreteModel", "design_matrices", "discrete_model", "is_lti"]


class DiscreteModel(NamedTuple):
    """``x+ = A x + B u``, ``y = C x + D u`` at sample time ``dt`` (s)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    #: the system's input, output and state names (python-control's labels)
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    states: tuple[str, ...] = ()


def is_lti(obj: Any) -> bool:
    """Whether ``obj`` is a python-control LTI system (without importing python-control
    for the plain arrays most designs get)."""
    if not type(obj).__module__.startswith("control"):
        return False
    import control

    return isinstance(obj, control.LTI)


def discrete_model(sys: Any, dt: float | None, *, param: str = "sys") -> DiscreteModel:
    """The discrete matrices of the python-control LTI system ``sys``.

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
        Continuous (``sys.dt == 0``) or discrete.
    dt : float or None
        The sample time. Needed for a continuous system (discretised by zero-order hold)
        and for a discrete one whose ``dt`` is ``True`` (unspecified); a discrete system
        with a sample time of its own takes it, and another ``dt`` is an error.
    param : str
        The parameter's name in messages.
    """
    import control

    if not isinstance(sys, control.LTI):
        raise ParameterError(f"`{param}` must be a python-control LTI system; got "
                             f"{type(sys).__name__}.")
    if not isinstance(sys, control.StateSpace):
        try:
            sys = control.ss(sys)
        except Exception as exc:  # noqa: BLE001 - e.g. an FRD has no realisation
            raise ParameterError(f"`{param}`: the {type(sys).__name__} has no state-space "
                                 f"realisation (control.ss: {exc}).") from None
    given = None if dt is None else positive_float("dt", dt)
    if sys.isdtime(strict=True):
        own = None if sys.dt is True else float(sys.dt)
        if own is not None and given is not None and abs(own - given) > 1e-12 * own:
            raise ParameterError(f"`dt` must be the discrete system's own sample time "
                                 f"{own!r} s (or None); got {given!r}.")
        step = own if own is not None else given
        if step is None:
            raise ParameterError(f"`dt` must be given for `{param}`, a discrete system with "
                                 f"an unspecified sample time (dt=True); got None.")
        dsys = sys
    else:
        if given is None:
            raise ParameterError(f"`dt` must be given to discretise the continuous `{param}` "
                                 f"(zero-order hold); got None.")
        step = given
        dsys = control.c2d(sys, step, method="zoh")

    def arr(M) -> np.ndarray:
        return np.array(M, dtype=float)

    return DiscreteModel(arr(dsys.A), arr(dsys.B), arr(dsys.C), arr(dsys.D), float(step),
                         tuple(map(str, sys.input_labels)), tuple(map(str, sys.output_labels)),
                         tuple(map(str, sys.state_labels)))


def design_matrices(A: Any, B: Any, dt: float | None) -> tuple[Any, Any, float | None]:
    """A design's ``(A, B, dt)`` from its first arguments: a python-control system as
    ``A`` (``B`` None) gives its discrete matrices at ``dt`` (:func:`discrete_model`);
    arrays pass through as they are."""
    if is_lti(A):
        if B is not None:
            raise ParameterError(f"`B` must be None when `A` is a python-control system (its "
                                 f"B is used); got {type(B).__name__}.")
        model = discrete_model(A, dt, param="A")
        return model.A, model.B, model.dt
    if B is None:
        raise ParameterError("`B` must be given with an array `A` (or pass a python-control "
                             "StateSpace as `A`); got None.")
    return A, B, dt
