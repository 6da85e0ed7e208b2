"""A discrete vector PID with anti-windup, and step-response metrics (any plant)."""

from __future__ import annotations

import math

import numpy as np
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.validate import as_array, positive_float, positive_int

__all__ = ["PID", "step_response_metrics"]


class PID:
    """Discrete vector PID with derivative on the measurement, a first-order
    derivative filter, output limits and anti-windup (the integrator is frozen
    on an axis while its output saturates in the direction of the error).

    ``u = kp e + ki integral(e) - kd d(y)/dt``, with ``e = r - y``.
    """

    def __init__(self, kp, ki, kd, dt: float, *, u_min=None, u_max=None, n_axes: int = 3,
                 d_filter: float = 0.02, instances: int | None = None):
        #: with N instances the signals are (N, n_axes) rows
        self.instances = None if instances is None else positive_int("instances", instances)

        def gain(name, v):
            # one gain per axis, or (with instances) one row per instance (tuning groups)
            a = as_array(name, v)
            if self.instances is not None and a.ndim == 2:
                if a.shape != (self.instances, n_axes):
                    raise ParameterError(f"`{name}` must have shape ({n_axes},) or "
                                         f"({self.instances}, {n_axes}); got {a.shape}.")
                return a.copy()
            return np.broadcast_to(a, (n_axes,)).copy()

        self.kp, self.ki, self.kd = (gain(n, v) for n, v in (("kp", kp), ("ki", ki), ("kd", kd)))
        self.n_axes = n_axes
        self.dt = positive_float("dt", dt)
        self.u_min = np.full(n_axes, -np.inf) if u_min is None else \
            np.broadcast_to(as_array("u_min", u_min), (n_axes,)).copy()
        self.u_max = np.full(n_axes, np.inf) if u_max is None else \
            np.broadcast_to(as_array("u_max", u_max), (n_axes,)).copy()
        if np.any(self.u_min >= self.u_max):
            raise ParameterError(f"`u_min` must be below `u_max` on every axis; got "
                                 f"{self.u_min.tolist()} and {self.u_max.tolist()}.")
        self.alpha = math.exp(-dt / positive_float("d_filter", d_filter))
        self.reset()

    def reset(self) -> None:
        shape = (self.n_axes,) if self.instances is None else (self.instances, self.n_axes)
        self.integral, self.dy = np.zeros(shape), np.zeros(shape)
        self.y_prev: np.ndarray | None = None

    def get_state(self):
        return (self.integral.copy(), self.dy.copy(),
                None if self.y_prev is None else self.y_prev.copy())

    def set_state(self, state) -> None:
        integral, dy, y_prev = state
        self.integral, self.dy = integral.copy(), dy.copy()
        self.y_prev = None if y_prev is None else y_prev.copy()

    def __call__(self, r: np.ndarray, y: np.ndarray, dy: np.ndarray | None = None) -> np.ndarray:
        """One update; ``dy`` is the measured rate (else a filtered difference)."""
        e = r - y
        if dy is None:
            raw = np.zeros_like(y) if self.y_prev is None else (y - self.y_prev) / self.dt
            self.dy = self.alpha * self.dy + (1.0 - self.alpha) * raw
            dy = self.dy
        self.y_prev = y.copy()
        u_free = self.kp * e + self.ki * self.integral - self.kd * dy
        u = np.clip(u_free, self.u_min, self.u_max)
        winding = ((u_free > self.u_max) & (e > 0)) | ((u_free < self.u_min) & (e < 0))
        self.integral += np.where(winding, 0.0, e * self.dt)
        return u


def step_response_metrics(t: np.ndarray, y: np.ndarray, target: float, start: float = 0.0,
                          band: float = 0.02) -> dict:
    """Overshoot (% of the step) and settling time (into +-band of the step,
    staying there) of a step response from ``start`` to ``target``."""
    step = target - start
    if step == 0:
        raise ParameterError("`target` must differ from `start` for a step response.")
    rel = (y - start) / step
    overshoot = max(0.0, float(np.max(rel)) - 1.0) * 100.0
    outside = np.flatnonzero(np.abs(rel - 1.0) > band)
    if outside.size == 0:
        settle = float(t[0])
    elif outside[-1] == len(t) - 1:
        settle = math.inf
    else:
        settle = float(t[outside[-1] + 1])
    return {"overshoot_pct": overshoot, "settling_time_s": settle - float(t[0]),
            "final_value": float(y[-1])}
