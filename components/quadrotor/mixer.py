"""Rotor mixer (eqs. 6-9) with saturation, actuator faults and motor lag."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from automaton.block import Block
from automaton.exceptions import ParameterError
from automaton.validate import in_range, nonnegative_float, positive_float, positive_int

from ..native import Buffers, Call, choose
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
    With ``instances = N`` every port holds N rows ((N, 1), (N, 3), ...) and
    ``faults`` maps an agent index to its fault schedule. ``kernel`` ('auto', 'c',
    'numpy') chooses the compiled output (:mod:`components.native`) or numpy.
    """

    def __init__(self, name: str, params: QuadrotorParams | None = None,
                 faults: Sequence[RotorFault] | Mapping[int, Sequence[RotorFault]] = (),
                 motor_tau: float | None = None, *, instances: int | None = None,
                 kernel: str = "auto"):
        self._lib = choose(kernel)
        lag = motor_tau is not None
        self.batched = instances is not None
        self.N = N = positive_int("instances", instances) if self.batched else 1

        def port(k):
            return (N, k) if self.batched else k

        super().__init__(name, {"f_t": port(1), "torque": port(3)},
                         {"thrusts": port(4), "f_t": port(1), "torque": port(3),
                          "saturated": port(1)}, feedthrough=not lag)
        self.params = params or QuadrotorParams()
        per_agent = dict(faults) if isinstance(faults, Mapping) else {0: faults}
        for agent, lst in per_agent.items():
            if not 0 <= agent < N:
                raise ParameterError(f"`faults`: agent {agent!r} is outside 0..{N - 1}.")
            for f in lst:
                if not isinstance(f, RotorFault):
                    raise ParameterError(f"`faults` must hold RotorFault; got "
                                         f"{type(f).__name__}.")
        self.faults = {a: tuple(lst) for a, lst in per_agent.items() if lst}
        # Efficiencies change only at the fault start times: (time, eta (N, 4)) after each.
        times = sorted({f.t_start for lst in self.faults.values() for f in lst})
        self._eta_at = [(tc, self._eta(tc)) for tc in times]
        self.motor_tau = None if not lag else positive_float("motor_tau", motor_tau)
        self._UT = _unmix_matrix(self.params).T.copy()
        self._MT = mixer_matrix(self.params).T.copy()
        self._w = np.zeros((N, 4))
        self.thrust = np.full((N, 4), self.params.m * self.params.g / 4)  # lag state
        if self._lib is not None:
            b = self._in = Buffers(f_t=(N,), tau=(N, 3), t_max=np.array([self.params.t_max]))
            self._out = tuple(Buffers(T=(N, 4), w=(N, 4), sat=(N, 1)) for _ in range(2))
            self._calls = [Call(self._lib.k_mixer_output, N, b.f_t, b.tau, self._UT, self._MT,
                                b.t_max, None, None, o.T, o.w, o.sat) for o in self._out]
            # the efficiency tables by identity (they are kept in _eta_at) -> address
            self._eta_ptr = {id(e): e.ctypes.data for _, e in self._eta_at}
            # the outputs of each buffer set: thrusts, f_t, torque, saturated
            self._views = [(o.T, o.w[:, :1], o.w[:, 1:], o.sat) if self.batched else
                           (o.T[0], o.w[0, :1], o.w[0, 1:], o.sat[0]) for o in self._out]
            self._flip = 0

    def _eta(self, t: float) -> np.ndarray:
        eta = np.ones((self.N, 4))
        for a, lst in self.faults.items():
            eta[a] = efficiency(lst, t)
        return eta

    def efficiency(self, t: float) -> np.ndarray | None:
        """eta_i(t) (N, 4), or None while every rotor is healthy."""
        eta = None
        for tc, e in self._eta_at:
            if t >= tc - 1e-12:
                eta = e
        return eta

    def initialize(self, t0: float) -> None:
        self.thrust = np.full((self.N, 4), self.params.m * self.params.g / 4)

    def _commanded(self) -> tuple[np.ndarray, np.ndarray]:
        w = self._w
        w[:, 0] = self.u["f_t"].reshape(self.N)
        w[:, 1:] = self.u["torque"].reshape(self.N, 3)
        T = w @ self._UT
        Ts = np.minimum(np.maximum(T, 0.0), self.params.t_max)
        return Ts, (Ts != T).sum(axis=1)

    def output(self, t: float) -> None:
        if self._lib is not None:
            return self._output_c(t)
        if self.motor_tau is None:
            T, nsat = self._commanded()
        else:
            T, nsat = self.thrust, np.zeros(self.N, dtype=int)
        eta = self.efficiency(t)
        if eta is not None:
            T = T * eta
        w = T @ self._MT
        sat = nsat[:, None].astype(float)
        if self.batched:
            self.y.update(thrusts=T, f_t=w[:, :1], torque=w[:, 1:], saturated=sat)
        else:
            self.y.update(thrusts=T[0], f_t=w[0, :1], torque=w[0, 1:], saturated=sat[0])

    def _output_c(self, t: float) -> None:
        b, N = self._in, self.N
        self._flip ^= 1
        b.f_t[...] = self.u["f_t"].reshape(N)
        b.tau[...] = self.u["torque"]  # (N, 3), or (3,) broadcast into N = 1
        call = self._calls[self._flip]
        if self._eta_at:
            eta = self.efficiency(t)
            call.a[6] = 0 if eta is None else self._eta_ptr[id(eta)]
        if self.motor_tau is not None:  # the lag state is a new array each step
            lag = np.ascontiguousarray(self.thrust)  # alive until the call returns
            call.a[7] = lag.ctypes.data
        call()
        y = self.y
        y["thrusts"], y["f_t"], y["torque"], y["saturated"] = self._views[self._flip]

    def do_step(self, t: float, h: float) -> None:
        if self.motor_tau is not None:
            T, _ = self._commanded()
            self.thrust = self.thrust + (1.0 - np.exp(-h / self.motor_tau)) * (T - self.thrust)

    def get_state(self):
        return self.thrust.copy()

    def set_state(self, state) -> None:
        self.thrust = np.array(state, dtype=float).reshape(self.N, 4)
