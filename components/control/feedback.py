"""Saturated linear state feedback as a controller block: ``u = clip(K x)``.

The baseline every predictive controller is measured against: an LQR (or any
gain, e.g. a PD on the error) whose output is clipped onto the hard input
bounds and, optionally, onto the rate bounds around the last applied input.
Unlike the MPC it does not plan around the bounds; unlike the tube it has no
margin: each clip is counted (``clipped``, per instance) and logged as an event
``(t, instance, "clip")`` in ``events`` (see :class:`ControllerBlock`).
"""

from __future__ import annotations

import numpy as np
from hycosim.automaton.exceptions import ParameterError, ShapeError
from hycosim.automaton.validate import as_array

from .blocks import ControllerBlock, Index

__all__ = ["SaturatedFeedback"]


class SaturatedFeedback(ControllerBlock):
    """``u = clip(K x, [u_min, u_max] and [u_prev + du_min, u_prev + du_max])``.

    Parameters
    ----------
    name : str
    K : array (m, n)
        The gain (``u = K x``; an LQR gain is negative definite on its loop).
    u_min, u_max : arrays (m,)
        Hard input bounds, ``u_min <= 0 <= u_max``.
    du_min, du_max : arrays (m,), optional
        Bounds on the change per sample; ``None`` leaves the rate free (a PD).
    instances, period :
        As :class:`ControllerBlock`.
    """

    def __init__(self, name: str, K, u_min, u_max, du_min=None, du_max=None, *,
                 instances: int | None = None, period: float | None = None):
        K = as_array("K", K)
        if K.ndim != 2:
            raise ShapeError(f"`K` must be a matrix (m, n); got shape {K.shape}.")
        m, n = K.shape
        super().__init__(name, n, m, instances=instances, period=period, kernel="numpy")
        self.K = K
        self._KT = K.T.copy()
        self.u_min, self.u_max = as_array("u_min", u_min, (m,)), as_array("u_max", u_max, (m,))
        if np.any(self.u_min > 0) or np.any(self.u_max < 0):
            raise ParameterError(f"`u_min` <= 0 <= `u_max` is needed; got {self.u_min.tolist()}"
                                 f" and {self.u_max.tolist()}.")
        if (du_min is None) != (du_max is None):
            raise ParameterError("`du_min` and `du_max` must be given together; got "
                                 f"du_min={du_min!r}, du_max={du_max!r}.")
        self.du_min = self.du_max = None
        if du_min is not None and du_max is not None:
            lo, hi = as_array("du_min", du_min, (m,)), as_array("du_max", du_max, (m,))
            if np.any(lo > 0) or np.any(hi < 0):
                raise ParameterError(f"`du_min` <= 0 <= `du_max` is needed; got "
                                     f"{lo.tolist()} and {hi.tolist()}.")
            self.du_min, self.du_max = lo, hi
        self.clipped = np.zeros(self.N, dtype=np.int64)

    def initialize(self, t0: float) -> None:
        super().initialize(t0)
        self.clipped[:] = 0

    def _control(self, t: float, idx: Index) -> np.ndarray:
        U = self.rows("x")[idx] @ self._KT
        lo, hi = self.u_min, self.u_max
        if self.du_min is not None:
            prev = self.u_prev[idx]
            lo, hi = np.maximum(lo, prev + self.du_min), np.minimum(hi, prev + self.du_max)
        out = ((U < lo) | (U > hi)).any(axis=1)
        if out.any():
            rows = self._rows[idx][out]
            self.clipped[rows] += 1
            self._log(t, rows, "clip")
            U = np.minimum(np.maximum(U, lo), hi)
        self._n_fast[idx] += 1
        return U

    def _solver_state(self):
        return self.clipped.copy()

    def _set_solver_state(self, state) -> None:
        self.clipped[:] = state
