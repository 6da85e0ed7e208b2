"""Reference trajectories: ``out`` (9) = position, velocity, acceleration."""

from __future__ import annotations

import math

import numpy as np
from hycosim.automaton.block import Block
from hycosim.automaton.validate import as_array, nonnegative_float, positive_float

__all__ = ["CircleReference", "FormationSlots"]


class CircleReference(Block):
    """``r(t) = [R cos(w t), R sin(w t), h]`` with ``w = 2 pi / period``
    (radius 0 gives a hover point), and its two exact derivatives."""

    stateless = True

    def __init__(self, name: str, radius: float, period: float, altitude: float):
        super().__init__(name, outputs={"out": 9})
        self.R = nonnegative_float("radius", radius)
        self.w = 2.0 * math.pi / positive_float("period", period)
        self.h = float(altitude)

    def at(self, t: float) -> np.ndarray:
        R, w = self.R, self.w
        c, s = math.cos(w * t), math.sin(w * t)
        return np.array([R * c, R * s, self.h, -R * w * s, R * w * c, 0.0,
                         -R * w * w * c, -R * w * w * s, 0.0])

    def output(self, t: float) -> None:
        self.y["out"] = self.at(t)


class FormationSlots(Block):
    """Each agent's own reference: ``reference`` (9) -> ``slots`` (N, 9), the
    reference moved by the agent's offset (position only)."""

    stateless = True

    def __init__(self, name: str, offsets):
        off = as_array("offsets", offsets, (None, 3))
        super().__init__(name, {"reference": 9}, {"slots": (off.shape[0], 9)}, feedthrough=True)
        self._add = np.hstack([off, np.zeros((off.shape[0], 6))])

    def output(self, t: float) -> None:
        self.y["slots"] = self.u["reference"] + self._add
