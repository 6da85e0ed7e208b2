"""Rotor mixer (eqs. 6-9) with saturation, actuator faults and motor lag."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from hycosim.automaton.block import Block
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.native import (
    Buffers,
    Frozen,
    Library,
    Signature,
    Twin,
    accelerate,
    agree,
    register,
)
from hycosim.automaton.validate import in_range, nonnegative_float, positive_float, positive_int

from ..native import MATH_H
from .plant import QuadrotorParams, _unmix_matrix, mixer_matrix

__all__ = ["RotorFault", "MixerKernel", "MixerTwin", "Mixer", "CommandDelay", "efficiency",
           "LIBRARY"]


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


class MixerKernel:
    """The mixer's output for N agents in numpy: the reference of its compiled twin
    (:class:`MixerTwin`). ``UT``, ``MT`` (4 x 4) are the
    transposed unmixing and mixing matrices, ``t_max`` the rotor limit, ``lagged``
    whether the thrusts come from a motor lag state."""

    def __init__(self, N: int, UT: np.ndarray, MT: np.ndarray, t_max: float, lagged: bool):
        self.N, self.UT, self.MT, self.t_max, self.lagged = N, UT, MT, t_max, lagged
        self._w = np.zeros((N, 4))

    def commanded(self, f_t, tau) -> tuple[np.ndarray, np.ndarray]:
        """The commanded rotor thrusts (N, 4), saturated, and how many hit a limit (N,)."""
        w = self._w
        w[:, 0] = f_t.reshape(self.N)
        w[:, 1:] = tau.reshape(self.N, 3)
        T = w @ self.UT
        Ts = np.minimum(np.maximum(T, 0.0), self.t_max)
        return Ts, (Ts != T).sum(axis=1)

    def output(self, f_t, tau, eta: np.ndarray | None, lag: np.ndarray | None):
        """Actual thrusts (N, 4), re-mixed ``f_t`` (N, 1) and torque (N, 3), and the
        saturated count (N, 1), from the commands (or the lagged thrusts ``lag``) and the
        efficiencies ``eta`` (N, 4; None: healthy)."""
        if lag is None:
            T, nsat = self.commanded(f_t, tau)
        else:
            T, nsat = lag, np.zeros(self.N, dtype=int)
        if eta is not None:
            T = T * eta
        w = T @ self.MT
        return T, w[:, :1], w[:, 1:], nsat[:, None].astype(float)


class Mixer(Block):
    """Commanded ``f_t`` (1) and ``torque`` (3) -> rotor thrusts, saturated to
    ``[0, t_max]``, times the efficiencies ``eta_i(t)``, optionally through a
    first-order motor lag ``motor_tau`` (exactly discretised per step).

    Outputs ``thrusts`` (4, actual), ``f_t`` (1) and ``torque`` (3) re-mixed
    from the actual thrusts, and ``saturated`` (1: how many rotors hit a limit).
    With ``instances = N`` every port holds N rows ((N, 1), (N, 3), ...) and
    ``faults`` maps an agent index to its fault schedule. ``kernel`` ('auto', 'c',
    'numpy') chooses the compiled kernel (:class:`MixerTwin`) or numpy
    (:class:`MixerKernel`). The parameters are fixed once built.
    """

    params, faults, motor_tau = Frozen(), Frozen(), Frozen()

    def __init__(self, name: str, params: QuadrotorParams | None = None,
                 faults: Sequence[RotorFault] | Mapping[int, Sequence[RotorFault]] = (),
                 motor_tau: float | None = None, *, instances: int | None = None,
                 kernel: str = "auto"):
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
        self.motor_tau = self._tau = None if not lag else positive_float("motor_tau", motor_tau)
        self._k = accelerate("mixer", kernel, MixerKernel(
            N, _unmix_matrix(self.params).T.copy(), mixer_matrix(self.params).T.copy(),
            self.params.t_max, lag))
        self.thrust = np.full((N, 4), self.params.m * self.params.g / 4)  # lag state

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

    def output(self, t: float) -> None:
        T, f_t, tau, sat = self._k.output(self.u["f_t"], self.u["torque"],
                                          self.efficiency(t) if self._eta_at else None,
                                          None if self._tau is None else self.thrust)
        y = self.y
        if self.batched:
            y["thrusts"], y["f_t"], y["torque"], y["saturated"] = T, f_t, tau, sat
        else:
            y["thrusts"], y["f_t"], y["torque"], y["saturated"] = T[0], f_t[0], tau[0], sat[0]

    def do_step(self, t: float, h: float) -> None:
        if self.motor_tau is not None:
            T, _ = self._k.commanded(self.u["f_t"], self.u["torque"])
            self.thrust = self.thrust + (1.0 - np.exp(-h / self.motor_tau)) * (T - self.thrust)

    def get_state(self):
        return self.thrust.copy()

    def set_state(self, state) -> None:
        self.thrust = np.array(state, dtype=float).reshape(self.N, 4)

    def native_plan(self, h: float):
        """The mixer's part in a native step (:mod:`automaton.chain`): its compiled call,
        the efficiency table rebound at the fault times (a fleet block without a motor
        lag, compiled kernel only)."""
        if not self.batched or self._tau is not None or not isinstance(self._k, MixerTwin):
            return None
        return self._k.plan(self)


#: The compiled mixer (``mixer.c``).
LIBRARY = Library("mixer", [Path(__file__).resolve().parent / "mixer.c"], [
    Signature("k_mixer_output", """
        int N; const double *f_t; const double *tau; const double *UT; const double *MT;
        double t_max; const double *eta?; const double *lag?; double *T; double *w;
        double *sat"""),
], [MATH_H])


class MixerTwin(Twin):
    """:class:`MixerKernel` in C (``mixer.c``)."""

    def __init__(self, ref: MixerKernel, lib) -> None:
        super().__init__(ref, lib, LIBRARY)
        N = ref.N
        b = self._in = Buffers(f_t=(N,), tau=(N, 3), lag=(N, 4))
        out = tuple(Buffers(T=(N, 4), w=(N, 4), sat=(N, 1)) for _ in range(2))
        self._calls = [self.bind(
            "k_mixer_output", N=N, f_t=b.f_t, tau=b.tau, UT=ref.UT, MT=ref.MT, t_max=ref.t_max,
            eta=None, lag=b.lag if ref.lagged else None, T=o.T, w=o.w, sat=o.sat) for o in out]
        self._views = [(o.T, o.w[:, :1], o.w[:, 1:], o.sat) for o in out]
        self._eta: object = None  # the efficiency table bound to the calls
        self._flip, self._N = 0, N

    def plan(self, blk: Mixer):
        """The native step of ``blk`` (:class:`automaton.chain.Plan`): outputs in buffer
        f0 ^ 1 ^ p at phase p; before each step the efficiencies of its time bound."""
        from hycosim.automaton.chain import Op, Plan

        b, f0 = self._in, self._flip
        names = ("thrusts", "f_t", "torque", "saturated")

        def before(t: float) -> None:
            eta = blk.efficiency(t) if blk._eta_at else None
            if eta is not self._eta:  # the tables change at the fault start times only
                for c in self._calls:
                    c.set(eta=eta)
                self._eta = eta

        def sync(phase: int) -> None:
            self._flip = f0 ^ 1 ^ phase
            blk.y.update(zip(names, self._views[self._flip], strict=True))

        return Plan({"f_t": [b.f_t], "torque": [b.tau]},
                    tuple(dict(zip(names, self._views[f0 ^ 1 ^ p], strict=True)) for p in (0, 1)),
                    tuple([Op(self._calls[f0 ^ 1 ^ p])] for p in (0, 1)), sync=sync,
                    before=before if blk._eta_at else None)

    def output(self, f_t, tau, eta, lag):
        b = self._in
        self._flip ^= 1
        b.f_t[...] = f_t.reshape(self._N)
        b.tau[...] = tau  # (N, 3), or (3,) broadcast into N = 1
        if eta is not self._eta:  # the tables change at the fault start times only
            for c in self._calls:
                c.set(eta=eta)
            self._eta = eta
        if lag is not None:
            b.lag[...] = lag
        self._calls[self._flip]()
        return self._views[self._flip]


def _selftest() -> None:
    """A fresh build against numpy: saturation, a partial and a total rotor fault, the
    motor lag."""
    rng = np.random.default_rng(1)
    n = 4
    faults = {0: [RotorFault(1, 0.6, 0.02)], 2: [RotorFault(3, 0.0, 0.03)]}
    agree(lambda k: Mixer("mix", faults=faults, motor_tau=0.02, instances=n, kernel=k),
          lambda k: {"f_t": rng.uniform(0, 40, (n, 1)), "torque": rng.normal(0, 0.5, (n, 3))},
          10)


register("mixer", LIBRARY, ["k_mixer_output"], "hycosim.components.quadrotor.mixer.MixerKernel",
         twin=MixerTwin, selftest=_selftest)


class CommandDelay(Block):
    """One sample of input delay: ``out(t_k) = in(t_{k-1})``, ``out(t_0) = x0``, for any
    port shape (a fleet's (N, 3) torque command). No direct feedthrough."""

    def __init__(self, name: str, shape, x0=None, period: float | None = None):
        super().__init__(name, {"in": shape}, {"out": shape}, period=period)
        self.x0 = np.zeros(shape) if x0 is None else np.broadcast_to(
            np.asarray(x0, dtype=float), shape).copy()
        self.x = self.x0.copy()

    def initialize(self, t0: float) -> None:
        self.x = self.x0.copy()

    def output(self, t: float) -> None:
        self.y["out"] = self.x.copy()

    def do_step(self, t: float, h: float) -> None:
        self.x = np.array(self.u["in"], dtype=float).reshape(self.x0.shape)

    def get_state(self):
        return self.x.copy()

    def set_state(self, state) -> None:
        self.x = state.copy()
