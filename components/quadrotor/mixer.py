"""Rotor mixer (eqs. 6-9) with saturation, actuator faults and motor lag."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from automaton.block import Block
from automaton.exceptions import ParameterError
from automaton.validate import in_range, nonnegative_float, positive_float

from .plant import QuadrotorParams, _unmix_matrix, mixer_matrix

__all__ = ["RotorFault", "Mixer", "efficiency"]


@dataclass(frozen=True)
class RotorFault:
    """From ``t_start`` on, rotor ``rotor`` (0..3) delivers ``eta`` times its command
    (the paper's "desired and actual actuation are not equal")."""

    rotor: int
    eta: float
    t_start: float = 0.0

    def __post_init__(self):
        if self.rotor not in (0, 1, 2, 3):
            raise ParameterError(f"`rotor` must be 0, 1, 2 or 3; got {self.rotor!r}.")
        in_range("eta", self.eta, 0.0, 1.0)
        nonnegative_float("t_start", self.t_start)


def efficiency(faults: Sequence[RotorFault], t: float) -> np.ndarray:
    """The efficiency factors eta_i(t) (4,) of a fault schedule (later faults win)."""
    eta = np.ones(4)
    for f in sorted(faults, key=lambda f: f.t_start):
        if t >= f.t_start - 1e-12:
            eta[f.rotor] = f.eta
    return eta


class Mixer(Block):
    """Commanded ``f_t`` (1) and ``torque`` (3) -> rotor thrusts, saturated to
    ``[0, t_max]``, times the efficiencies ``eta_i(t)``, optionally through a
    first-order motor lag ``motor_tau`` (exactly discretised per step).

    Outputs ``thrusts`` (4, actual), ``f_t`` (1) and ``torque`` (3) re-mixed
    from the actual thrusts, and ``saturated`` (1: how many rotors hit a limit).
    """

    def __init__(self, name: str, params: QuadrotorParams | None = None,
                 faults: Sequence[RotorFault] = (), motor_tau: float | None = None):
        lag = motor_tau is not None
        super().__init__(name, {"f_t": 1, "torque": 3},
                         {"thrusts": 4, "f_t": 1, "torque": 3, "saturated": 1},
                         feedthrough=not lag)
        self.params = params or QuadrotorParams()
        self.faults = tuple(faults)
        for f in self.faults:
            if not isinstance(f, RotorFault):
                raise ParameterError(f"`faults` must hold RotorFault; got {type(f).__name__}.")
        self.motor_tau = None if not lag else positive_float("motor_tau", motor_tau)
        self._U = _unmix_matrix(self.params)
        self._M = mixer_matrix(self.params)
        self._w = np.zeros(4)
        self.thrust = np.full(4, self.params.m * self.params.g / 4)  # lag state

    def initialize(self, t0: float) -> None:
        self.thrust = np.full(4, self.params.m * self.params.g / 4)

    def _commanded(self) -> tuple[np.ndarray, int]:
        w = self._w
        w[0] = self.u["f_t"][0]
        w[1:] = self.u["torque"]
        T = self._U @ w
        Ts = np.minimum(np.maximum(T, 0.0), self.params.t_max)
        return Ts, int((Ts != T).sum())

    def output(self, t: float) -> None:
        if self.motor_tau is None:
            T, nsat = self._commanded()
        else:
            T, nsat = self.thrust, 0
        if self.faults:
            T = T * efficiency(self.faults, t)
        w = self._M @ T
        y = self.y
        y["thrusts"], y["f_t"], y["torque"] = T, w[:1], w[1:]
        y["saturated"] = np.array([float(nsat)])

    def do_step(self, t: float, h: float) -> None:
        if self.motor_tau is not None:
            T, _ = self._commanded()
            self.thrust = self.thrust + (1.0 - np.exp(-h / self.motor_tau)) * (T - self.thrust)

    def get_state(self):
        return self.thrust.copy()

    def set_state(self, state) -> None:
        self.thrust = np.array(state, dtype=float)
