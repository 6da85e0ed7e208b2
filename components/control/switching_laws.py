"""Switching laws for :class:`~components.control.blocks.SwitchingController`: guards.

A guard is called ``guard(t, x, u)`` with the switch's inputs as ``(N, k)`` rows and
returns one signed value per instance; an :class:`~automaton.hybrid.Edge` with
direction +1 fires where it exceeds the edge's hysteresis, direction -1 where it
falls below minus the hysteresis. Besides the error guard of the paper
(:class:`automaton.family.InfNormGuard`), three laws to compare it against:

* :class:`ConstraintActivityGuard` - how close the primary MPC's unconstrained plan
  comes to a bound: its largest use of a bound over the control horizon (1 = on it),
  less a level. Switching on it engages the robust controller where the bounds are
  about to bind.
* :class:`DisturbanceGuard` - a filtered estimate of the disturbance from the model's
  one-step residual ``w_k = x_k - A x_{k-1} - B u_{k-1}``, per state component scaled
  by the half-widths of the tube's disturbance set W, less a level.
* :class:`RandomShareGuard` - the null hypothesis: a seeded random schedule that is
  positive (the second controller) in a share ``share`` of slots of ``period`` s,
  whatever the state, so a switched controller can be compared with a pure time share
  at the same share.

The guards that keep state (the residual filter) update once per sample time and
start again when time goes back (a new run), so a guard read by several edges in one
round gives one answer.
"""

from __future__ import annotations

import numpy as np
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.validate import as_array, positive_float

from .blocks import ControllerBlock
from .mpc import LinearMPC

__all__ = ["ConstraintActivityGuard", "DisturbanceGuard", "RandomShareGuard"]


def _level(value: float, name: str = "level") -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ParameterError(f"`{name}` must be a finite number > 0; got {value!r}.")
    return value


class ConstraintActivityGuard:
    """``g = max_j use_j - level``: the largest share of a bound the MPC's unconstrained
    plan uses, over its inputs and increments on the whole control horizon.

    Parameters
    ----------
    mpc : LinearMPC
        The primary MPC's design (its unconstrained gain ``K`` and bounds).
    block : ControllerBlock
        The block whose ``u_prev`` is the last applied input (any controller of the
        switch: the transfer is bumpless).
    level : float
        Share of a bound (> 0) above which the guard is positive.
    port : str
        The input holding the state.
    """

    def __init__(self, mpc: LinearMPC, block: ControllerBlock, level: float, port: str = "x"):
        if not isinstance(mpc, LinearMPC) or not isinstance(block, ControllerBlock):
            raise ParameterError(f"`mpc` must be a LinearMPC and `block` a ControllerBlock; got "
                                 f"{type(mpc).__name__} and {type(block).__name__}.")
        if mpc.reference or mpc.E is not None:
            raise ParameterError("`mpc` must regulate its state to 0 without a disturbance "
                                 "input (no reference, no E) for this guard.")
        self.mpc, self.block, self.port = mpc, block, port
        self.level = _level(level)
        m, Nc = mpc.m, mpc.Nc
        self._KxT, self._KuT = mpc.Kx.T.copy(), mpc.Ku.T.copy()
        self._du_c = np.tile(0.5 * (mpc.du_max + mpc.du_min), Nc)
        self._du_h = np.tile(0.5 * (mpc.du_max - mpc.du_min), Nc)
        self._u_c, self._u_h = 0.5 * (mpc.u_max + mpc.u_min), 0.5 * (mpc.u_max - mpc.u_min)
        self._m, self._Nc = m, Nc

    def __call__(self, t: float, x, u) -> np.ndarray:
        X, prev = u[self.port], self.block.u_prev
        dU = X @ self._KxT + prev @ self._KuT  # (N, Nc m), the plan without bounds
        use = np.abs(dU - self._du_c) / self._du_h
        Uk = prev[:, None, :] + np.cumsum(dU.reshape(len(X), self._Nc, self._m), axis=1)
        use_u = np.abs(Uk - self._u_c) / self._u_h
        return np.maximum(use.max(axis=1), use_u.max(axis=(1, 2))) - self.level


class DisturbanceGuard:
    """``g = max_j f_j / w_bar_j - level``, ``f`` the residual ``|x_k - A x_{k-1} - B
    u_{k-1}|`` low-pass filtered with time constant ``tau`` (first order, per instance).

    Parameters
    ----------
    A, B : arrays (n, n), (n, m)
        The model the controllers predict with.
    w_bar : array (n,)
        Scale per state component (the half-widths of the tube's W; zeros are skipped).
    block : ControllerBlock
        Supplies the last applied input ``u_prev``.
    level : float
        Threshold on the scaled estimate (> 0).
    dt, tau : float
        Sample period and filter time constant (s).
    """

    def __init__(self, A, B, w_bar, block: ControllerBlock, level: float, dt: float,
                 tau: float = 0.2, port: str = "x"):
        self.A, self.B = as_array("A", A), as_array("B", B)
        n = self.A.shape[0]
        w = as_array("w_bar", w_bar, (n,))
        if np.any(w < 0) or not np.any(w > 0):
            raise ParameterError(f"`w_bar` must be >= 0 with one entry > 0; got {w.tolist()}.")
        self._scale = np.where(w > 0, 1.0 / np.where(w > 0, w, 1.0), 0.0)
        self.block, self.port = block, port
        self.level = _level(level)
        dt, tau = positive_float("dt", dt), positive_float("tau", tau)
        self.gain = 1.0 - np.exp(-dt / tau)
        self._t = np.inf
        self._x: np.ndarray | None = None
        self._f, self._g = np.zeros(0), np.zeros(0)

    def __call__(self, t: float, x, u) -> np.ndarray:
        if t != self._t:  # once per sample: the edges of one round share the answer
            X = np.array(u[self.port], dtype=float)
            if self._x is None or t < self._t:  # a (new) run starts: no residual yet
                self._f = np.zeros_like(X)
            else:
                w = np.abs(X - self._x @ self.A.T - self.block.u_prev @ self.B.T)
                self._f += self.gain * (w - self._f)
            self._x, self._t = X, t
            self._g = (self._f * self._scale).max(axis=1) - self.level
        return self._g


class RandomShareGuard:
    """+1 in a seeded random share ``share`` of the slots of ``period`` s, else -1, per
    instance (``seeds``, one per instance), whatever the state: the time-sharing null."""

    def __init__(self, share: float, period: float, seeds, horizon: float):
        share = float(share)
        if not 0.0 <= share <= 1.0:
            raise ParameterError(f"`share` must be in [0, 1]; got {share!r}.")
        self.share, self.period = share, positive_float("period", period)
        slots = int(np.ceil(positive_float("horizon", horizon) / self.period)) + 2
        self.table = np.array([np.random.default_rng(int(s)).random(slots) < share
                               for s in seeds]).T  # (slots, N)

    def __call__(self, t: float, x, u) -> np.ndarray:
        k = min(int(t / self.period + 1e-9), len(self.table) - 1)
        return np.where(self.table[k], 1.0, -1.0)
