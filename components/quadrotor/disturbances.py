"""Disturbance sources (D10): each a block with output ``out`` (3), a start
time, a seed where random, and a :meth:`bound` (per-axis magnitude bound,
what the tube's disturbance set W is built from).

Rotor faults are efficiency factors of the mixer: see
:class:`components.quadrotor.mixer.RotorFault`.
"""

from __future__ import annotations

import numpy as np

from automaton.block import Block
from automaton.validate import as_array, nonnegative_float, positive_float

__all__ = ["WhiteNoise", "ConstantDisturbance", "Sinusoid"]


class _Source(Block):
    def __init__(self, name: str, t_start: float):
        super().__init__(name, outputs={"out": 3})
        self.t_start = nonnegative_float("t_start", t_start)

    def _on(self, t: float) -> bool:
        return t >= self.t_start - 1e-12

    def bound(self) -> np.ndarray:  # pragma: no cover - every source overrides
        raise NotImplementedError


class WhiteNoise(_Source):
    """Zero-mean Gaussian samples, one per step, clipped at ``clip`` sigma
    (so the noise is bounded, as the tube needs), from ``t_start`` on.

    ``sigma`` (3,) in the signal's unit (rad/s^2 on the attitude axes).
    """

    def __init__(self, name: str, sigma, *, t_start: float = 0.0, seed: int = 0,
                 clip: float = 3.0):
        super().__init__(name, t_start)
        self.sigma = np.broadcast_to(as_array("sigma", sigma), (3,)).copy()
        if np.any(self.sigma < 0):
            from automaton.exceptions import ParameterError
            raise ParameterError(f"`sigma` must be >= 0 per axis; got {self.sigma.tolist()}.")
        self.clip = positive_float("clip", clip)
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)

    def initialize(self, t0: float) -> None:
        self._rng = np.random.default_rng(self.seed)

    def output(self, t: float) -> None:
        if self._on(t):
            z = np.clip(self._rng.standard_normal(3), -self.clip, self.clip)
            self.y["out"] = self.sigma * z
        else:
            self.y["out"] = np.zeros(3)

    def bound(self) -> np.ndarray:
        return self.clip * self.sigma

    def get_state(self):
        return self._rng.bit_generator.state

    def set_state(self, state) -> None:
        self._rng.bit_generator.state = state


class ConstantDisturbance(_Source):
    """A constant ``value`` (3,) from ``t_start`` on."""

    stateless = True

    def __init__(self, name: str, value, *, t_start: float = 0.0):
        super().__init__(name, t_start)
        self.value = as_array("value", value, (3,))

    def output(self, t: float) -> None:
        self.y["out"] = self.value if self._on(t) else np.zeros(3)

    def bound(self) -> np.ndarray:
        return np.abs(self.value)


class Sinusoid(_Source):
    """``amplitude * sin(2 pi f (t - t_start) + phase)`` per axis, from ``t_start``."""

    stateless = True

    def __init__(self, name: str, amplitude, frequency, *, phase=0.0, t_start: float = 0.0):
        super().__init__(name, t_start)
        self.amplitude = np.broadcast_to(as_array("amplitude", amplitude), (3,)).copy()
        self.frequency = np.broadcast_to(as_array("frequency", frequency), (3,)).copy()
        self.phase = np.broadcast_to(as_array("phase", phase), (3,)).copy()

    def output(self, t: float) -> None:
        if self._on(t):
            w = 2 * np.pi * self.frequency * (t - self.t_start) + self.phase
            self.y["out"] = self.amplitude * np.sin(w)
        else:
            self.y["out"] = np.zeros(3)

    def bound(self) -> np.ndarray:
        return np.abs(self.amplitude)
