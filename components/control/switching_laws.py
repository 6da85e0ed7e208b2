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
from .groups import TuningGroups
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
    mpc : LinearMPC or sequence of LinearMPC
        The primary MPC's design (its unconstrained gain ``K`` and bounds), or one per
        tuning group (with ``groups``).
    block : ControllerBlock
        The block whose ``u_prev`` is the last applied input (any controller of the
        switch: the transfer is bumpless).
    level : float or sequence of float
        Share of a bound (> 0) above which the guard is positive (one per group with
        ``groups``).
    port : str
        The input holding the state.
    groups : sequence of int, optional
        Tuning groups: the instances of each design, in order; each group's rows get what
        a guard of its design and level alone would give them.
    """

    def __init__(self, mpc, block: ControllerBlock, level, port: str = "x", groups=None):
        designs = [mpc] if groups is None else list(mpc)
        levels = [level] if groups is None else list(level)
        if not all(isinstance(d, LinearMPC) for d in designs) or \
                not isinstance(block, ControllerBlock):
            raise ParameterError(f"`mpc` must be a LinearMPC (one per tuning group) and "
                                 f"`block` a ControllerBlock; got {type(mpc).__name__} and "
                                 f"{type(block).__name__}.")
        if any(d.reference or d.E is not None for d in designs):
            raise ParameterError("`mpc` must regulate its state to 0 without a disturbance "
                                 "input (no reference, no E) for this guard.")
        self.block, self.port = block, port
        self.groups = None if groups is None else TuningGroups(groups, block.N)
        if self.groups is not None and not len(self.groups) == len(designs) == len(levels):
            raise ParameterError(f"`mpc` and `level` need one entry per tuning group "
                                 f"({len(self.groups)}); got {len(designs)} and {len(levels)}.")
        self._parts = [self._part(d, _level(v)) for d, v in zip(designs, levels, strict=True)]
        self.mpc, self.level = designs[0], self._parts[0]["level"]

    @staticmethod
    def _part(mpc: LinearMPC, level: float) -> dict:
        m, Nc = mpc.m, mpc.Nc
        return {"level": level, "KxT": mpc.Kx.T.copy(), "KuT": mpc.Ku.T.copy(),
                "du_c": np.tile(0.5 * (mpc.du_max + mpc.du_min), Nc),
                "du_h": np.tile(0.5 * (mpc.du_max - mpc.du_min), Nc),
                "u_c": 0.5 * (mpc.u_max + mpc.u_min), "u_h": 0.5 * (mpc.u_max - mpc.u_min),
                "m": m, "Nc": Nc}

    @staticmethod
    def _use(X: np.ndarray, prev: np.ndarray, p: dict) -> np.ndarray:
        dU = X @ p["KxT"] + prev @ p["KuT"]  # (N, Nc m), the plan without bounds
        use = np.abs(dU - p["du_c"]) / p["du_h"]
        Uk = prev[:, None, :] + np.cumsum(dU.reshape(len(X), p["Nc"], p["m"]), axis=1)
        use_u = np.abs(Uk - p["u_c"]) / p["u_h"]
        return np.maximum(use.max(axis=1), use_u.max(axis=(1, 2))) - p["level"]

    def __call__(self, t: float, x, u) -> np.ndarray:
        X, prev = u[self.port], self.block.u_prev
        if self.groups is None:
            return self._use(X, prev, self._parts[0])
        out = np.empty(len(X))
        for g, rows in enumerate(self.groups.slices):
            out[rows] = self._use(X[rows], prev[rows], self._parts[g])
        return out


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
    level : float or array (N,)
        Threshold on the scaled estimate (> 0), or one per instance (tuning groups).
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
        if np.ndim(level) == 0:
            self.level: float | np.ndarray = _level(level)
        else:
            lv = np.array(level, dtype=float)
            for v in lv:
                _level(v)
            self.level = lv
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
    instance (``seeds``, one per instance), whatever the state: the time-sharing null.
    With ``groups`` (tuning groups: the instances of each, in order) ``share`` and
    ``period`` hold one value per group."""

    def __init__(self, share, period, seeds, horizon: float, groups=None):
        seeds = [int(s) for s in seeds]
        shares = [share] if groups is None else list(share)
        periods = [period] if groups is None else list(period)
        tg = None if groups is None else TuningGroups(groups, len(seeds))
        if tg is not None and not len(tg) == len(shares) == len(periods):
            raise ParameterError(f"`share` and `period` need one value per tuning group "
                                 f"({len(tg)}); got {len(shares)} and {len(periods)}.")
        slices = [slice(None)] if tg is None else tg.slices
        self._parts = []
        for sh, pe, rows in zip(shares, periods, slices, strict=True):
            sh = float(sh)
            if not 0.0 <= sh <= 1.0:
                raise ParameterError(f"`share` must be in [0, 1]; got {sh!r}.")
            pe = positive_float("period", pe)
            slots = int(np.ceil(positive_float("horizon", horizon) / pe)) + 2
            table = np.array([np.random.default_rng(s).random(slots) < sh
                              for s in seeds[rows]]).T  # (slots, N)
            self._parts.append((rows, pe, table))
        self.share, self.period = float(shares[0]), self._parts[0][1]
        self.table = self._parts[0][2]
        self._N = len(seeds)

    @staticmethod
    def _sign(t: float, period: float, table: np.ndarray) -> np.ndarray:
        k = min(int(t / period + 1e-9), len(table) - 1)
        return np.where(table[k], 1.0, -1.0)

    def __call__(self, t: float, x, u) -> np.ndarray:
        if len(self._parts) == 1:
            return self._sign(t, self.period, self.table)
        out = np.empty(self._N)
        for rows, period, table in self._parts:
            out[rows] = self._sign(t, period, table)
        return out
