"""Saturated linear state feedback as a controller block: ``u = clip(K x)``.

The baseline every predictive controller is measured against: an LQR (or any
gain, e.g. a PD on the error) whose output is clipped onto the hard input
bounds and, optionally, onto the rate bounds around the last applied input.
Unlike the MPC it does not plan around the bounds; unlike the tube it has no
margin: each clip is counted (``clipped``, per instance) and logged as an event
``(t, instance, "clip")`` in ``events`` (see :class:`ControllerBlock`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from hycosim.automaton.exceptions import ParameterError, ShapeError
from hycosim.automaton.validate import as_array

from .blocks import ControllerBlock, Index
from .groups import TuningGroups

__all__ = ["SaturatedFeedback"]


class SaturatedFeedback(ControllerBlock):
    """``u = clip(K x, [u_min, u_max] and [u_prev + du_min, u_prev + du_max])``.

    Parameters
    ----------
    name : str
    K : array (m, n), or a sequence of them
        The gain (``u = K x``; an LQR gain is negative definite on its loop), or one
        gain per tuning group (with ``groups``).
    u_min, u_max : arrays (m,)
        Hard input bounds, ``u_min <= 0 <= u_max``.
    du_min, du_max : arrays (m,), optional
        Bounds on the change per sample; ``None`` leaves the rate free (a PD).
    instances, period :
        As :class:`ControllerBlock`.
    groups : sequence of int, optional
        Tuning groups: the instances of each gain of ``K``, in order
        (:class:`~components.control.groups.TuningGroups`).
    """

    def __init__(self, name: str, K, u_min, u_max, du_min=None, du_max=None, *,
                 instances: int | None = None, period: float | None = None,
                 groups: Sequence[int] | None = None):
        gains = [as_array("K", k) for k in K] if groups is not None else [as_array("K", K)]
        if any(k.ndim != 2 or k.shape != gains[0].shape for k in gains):
            raise ShapeError(f"`K` must be a matrix (m, n) (one per tuning group, all of one "
                             f"shape); got shapes {[k.shape for k in gains]}.")
        m, n = gains[0].shape
        super().__init__(name, n, m, instances=instances, period=period, kernel="numpy")
        if groups is not None:
            if instances is None:
                raise ParameterError("`groups` needs a fleet block (`instances`); got "
                                     "instances=None.")
            self.groups = TuningGroups(groups, self.N)
            if len(self.groups) != len(gains):
                raise ShapeError(f"`groups` must give the instances of each of the "
                                 f"{len(gains)} gains; got {len(self.groups)} sizes.")
        self.K = gains[0]
        #: the gains, one per tuning group (one without groups)
        self.designs = gains
        self._KT = self.K.T.copy()
        self._KTs = [k.T.copy() for k in gains]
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
        if self.groups is None:
            U = self.rows("x")[idx] @ self._KT
        else:  # each tuning group's gain on its rows
            X = self.rows("x")
            U = np.empty((self.N if isinstance(idx, slice) else len(idx), self.m))
            for g, pos, inst in self.groups.split(idx):
                U[pos] = X[inst] @ self._KTs[g]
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
