"""Fault-aware control allocation and rotor-efficiency estimation (DESIGN D22).

The attitude controllers and the position layer ask for a wrench ``w = [f_t,
tau]`` (what the vehicle should receive). With rotor efficiencies ``eta`` (the
mixer's fault model: rotor i delivers ``eta_i`` times its command) the
delivered wrench of commanded thrusts ``T`` is ``M diag(eta) T``, M the
invertible mixer matrix of eqs. (6)-(9). :class:`ControlAllocator` inverts
that exactly, ``T = diag(eta)^-1 M^-1 w``, and handles saturation in closed
form: when a rotor would leave ``[0, t_max]`` it gives up yaw torque first
(the weakest axis, and the one a quadrotor can lose without falling): the
thrusts ``T(tau3) = T0 + tau3 g`` are affine in the yaw torque, each rotor's
limits give an interval of admissible ``tau3``, and the allocator takes the
point of their intersection closest to the requested yaw (exact: the wrench
with the requested thrust, roll and pitch and the nearest realisable yaw).
If no yaw makes every rotor feasible the thrusts are clipped (the mixer would
clip them anyway). It outputs the nominal-model wrench ``M T`` of its
commands, which the unchanged :class:`~components.quadrotor.mixer.Mixer`
maps back to ``T`` (so the mixer's compiled kernel is untouched); the
allocator itself is numpy (one vectorised call for the fleet).

:class:`RotorEfficiencyEstimator` estimates ``eta`` where it is not given,
from the torque-disturbance estimate ``d`` of a
:class:`~components.control.blocks.DisturbanceEstimator` (delivered minus
requested torque): with the allocator's belief ``eta_hat``,
``d = M_tau diag(eta - eta_hat) T`` (``M_tau`` the torque rows of M). Under the
single-fault hypothesis each rotor k explains d by ``s_k M_tau[:, k]``. The
rotor with the smallest residual (in torque units scaled per axis by the arm
and drag lever) is isolated when, for ``confirm`` samples in a row, its fit
explains most of d and d exceeds a detection threshold; from then on
``eta_hat_k`` moves by ``gain * s_k / T_k`` every sample (no threshold, so the
estimate converges to the truth instead of stopping at the threshold; the
small gain averages the noise out).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from hycosim.automaton.block import Block
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.validate import in_range, nonnegative_float, positive_int

from .mixer import RotorFault, efficiency
from .plant import QuadrotorParams, _unmix_matrix, mixer_matrix

__all__ = ["allocate", "ControlAllocator", "RotorEfficiencyEstimator"]


def allocate(w: np.ndarray, eta: np.ndarray, params: QuadrotorParams
             ) -> tuple[np.ndarray, np.ndarray]:
    """Commanded thrusts (k, 4) in ``[0, t_max]`` whose delivered wrench
    ``M diag(eta) T`` is ``w`` (k, 4), giving up yaw first when a rotor saturates.

    Returns the thrusts and a (k,) int array: 0 exact, 1 yaw reduced, 2 clipped.
    """
    w = np.atleast_2d(np.asarray(w, dtype=float))
    eta = np.broadcast_to(np.asarray(eta, dtype=float), (len(w), 4))
    Minv = _unmix_matrix(params)
    T = (w @ Minv.T) / eta
    tmax = params.t_max
    bad = ((T < 0.0) | (T > tmax)).any(axis=1)
    how = np.zeros(len(w), dtype=np.int64)
    if not bad.any():
        return T, how
    Tb, eb = T[bad], eta[bad]
    g = Minv[:, 3] / eb                       # dT / dtau3 per rotor
    T0 = Tb - w[bad, 3:4] * g                 # the thrusts at zero yaw torque
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (0.0 - T0) / g, (tmax - T0) / g  # each rotor: tau3 between a and b
    lo = np.where(g != 0, np.minimum(a, b), -np.inf).max(axis=1)
    hi = np.where(g != 0, np.maximum(a, b), np.inf).min(axis=1)
    ok = lo <= hi
    tau3 = np.clip(w[bad, 3], lo, hi)
    Ty = T0 + tau3[:, None] * g
    T[bad] = np.clip(np.where(ok[:, None], Ty, Tb), 0.0, tmax)  # and rounding at the ends
    how[bad] = np.where(ok, 1, 2)
    return T, how


class ControlAllocator(Block):
    """Requested ``f_t`` (1) and ``torque`` (3) -> the nominal-model wrench of
    fault-aware rotor commands (see :func:`allocate`), for the mixer.

    Parameters
    ----------
    name : str
    params : QuadrotorParams
    faults : RotorFault sequence or mapping agent -> sequence, optional
        Known efficiencies (the schedule the mixer applies). Without them the block
        has an input ``eta`` (4 per agent), e.g. from
        :class:`RotorEfficiencyEstimator`.
    instances : int, optional
        N agents ((N, k) ports), as the mixer.

    Outputs ``f_t`` (1), ``torque`` (3) and ``reduced`` (1: 0 exact, 1 yaw given up,
    2 clipped).
    """

    def __init__(self, name: str, params: QuadrotorParams | None = None,
                 faults: Sequence[RotorFault] | Mapping[int, Sequence[RotorFault]] | None = None,
                 *, instances: int | None = None):
        self.batched = instances is not None
        self.N = N = positive_int("instances", instances) if self.batched else 1

        def port(k):
            return (N, k) if self.batched else k

        self.known = faults is not None
        ins = {"f_t": port(1), "torque": port(3)}
        if not self.known:
            ins["eta"] = port(4)
        super().__init__(name, ins, {"f_t": port(1), "torque": port(3), "reduced": port(1)},
                         feedthrough=True)
        self.params = params or QuadrotorParams()
        per_agent = {} if faults is None else dict(faults) if isinstance(faults, Mapping) \
            else {0: faults}
        for agent, lst in per_agent.items():
            if not 0 <= agent < N or not all(isinstance(f, RotorFault) for f in lst):
                raise ParameterError(f"`faults` must map agents 0..{N - 1} to RotorFault "
                                     f"sequences; got {agent!r}: {lst!r}.")
        self.faults = {a: tuple(v) for a, v in per_agent.items() if v}
        self._MT = mixer_matrix(self.params).T.copy()

    def _eta(self, t: float) -> np.ndarray:
        # below 0.05 a rotor is treated as 0.05: one that delivers nothing has no inverse
        # (and the plus layout cannot hover on three rotors anyway)
        if not self.known:
            return np.clip(self.u["eta"].reshape(self.N, 4), 0.05, 1.0)
        eta = np.ones((self.N, 4))
        for a, lst in self.faults.items():
            eta[a] = efficiency(lst, t)
        return np.maximum(eta, 0.05)

    def output(self, t: float) -> None:
        w = np.empty((self.N, 4))
        w[:, 0] = self.u["f_t"].reshape(self.N)
        w[:, 1:] = self.u["torque"].reshape(self.N, 3)
        T, how = allocate(w, self._eta(t), self.params)
        out = T @ self._MT
        red = how[:, None].astype(float)
        if self.batched:
            self.y.update(f_t=out[:, :1], torque=out[:, 1:], reduced=red)
        else:
            self.y.update(f_t=out[0, :1], torque=out[0, 1:], reduced=red[0])


class RotorEfficiencyEstimator(Block):
    """Estimate of the rotor efficiencies from the torque-disturbance estimate.

    Inputs ``d`` (3: delivered minus requested torque, from a
    :class:`~components.control.blocks.DisturbanceEstimator`), ``f_t`` and
    ``torque`` (the allocator's output: the nominal-model wrench of the commanded
    thrusts). Output ``eta`` (4), read by :class:`ControlAllocator`. Discrete
    (``period``), no direct feedthrough: updated in ``do_step``.

    Parameters
    ----------
    gain : float in (0, 1]
        Share of the explained efficiency error corrected per sample.
    threshold : float
        Detection threshold on the scaled residual torque ``|S d|`` (N, with S =
        diag(1/l, 1/l, 1/C)); below it nothing is updated (noise).
    explained : float in (0, 1]
        The isolated rotor must explain at least this share of ``|S d|^2``.
    """

    def __init__(self, name: str, params: QuadrotorParams | None = None, *, gain: float = 0.02,
                 threshold: float = 0.5, explained: float = 0.8, confirm: int = 10,
                 period: float | None = None, instances: int | None = None):
        self.batched = instances is not None
        self.N = N = positive_int("instances", instances) if self.batched else 1

        def port(k):
            return (N, k) if self.batched else k

        super().__init__(name, {"d": port(3), "f_t": port(1), "torque": port(3)},
                         {"eta": port(4)}, period=period)
        self.params = p = params or QuadrotorParams()
        self.gain = in_range("gain", gain, 1e-9, 1.0)
        self.threshold = nonnegative_float("threshold", threshold)
        self.explained = in_range("explained", explained, 1e-9, 1.0)
        self.confirm = positive_int("confirm", confirm)
        scale = np.array([1.0 / p.l, 1.0 / p.l, 1.0 / p.C])
        Mt = mixer_matrix(p)[1:] * scale[:, None]          # scaled torque columns (3, 4)
        self._scale, self._Mt = scale, Mt
        self._norm2 = (Mt ** 2).sum(axis=0)                  # |column|^2 (4,)
        self._UT = _unmix_matrix(p).T.copy()
        self.eta = np.ones((N, 4))
        self.faulty = np.full(N, -1)                         #: isolated rotor per agent (-1: none)
        self.detected_at = np.full(N, np.nan)                #: isolation time per agent
        self._run = np.zeros((N, 2), dtype=np.int64)         # candidate rotor, samples in a row

    def initialize(self, t0: float) -> None:
        self.eta[:] = 1.0
        self.faulty[:] = -1
        self.detected_at[:] = np.nan
        self._run[:] = (-1, 0)

    def output(self, t: float) -> None:
        self.y["eta"] = self.eta.copy() if self.batched else self.eta[0].copy()

    def do_step(self, t: float, h: float) -> None:
        N = self.N
        d = self.u["d"].reshape(N, 3) * self._scale          # scaled residual (N, 3)
        w = np.empty((N, 4))
        w[:, 0] = self.u["f_t"].reshape(N)
        w[:, 1:] = self.u["torque"].reshape(N, 3)
        T = w @ self._UT                                     # commanded thrusts (N, 4)
        s = (d @ self._Mt) / self._norm2                     # fit per rotor (N, 4)
        d2 = (d ** 2).sum(axis=1)
        resid = d2[:, None] - s ** 2 * self._norm2           # |d - s_k m_k|^2
        rows = np.arange(N)
        k = np.argmin(resid, axis=1)
        # detection: the same rotor explains a residual above the threshold `confirm` times
        fire = (self.faulty < 0) & (np.sqrt(d2) > self.threshold) & \
            (resid[rows, k] <= (1.0 - self.explained) * d2)
        run = self._run
        same = fire & (run[:, 0] == k)
        run[:, 1] = np.where(same, run[:, 1] + 1, np.where(fire, 1, 0))
        run[:, 0] = np.where(fire, k, -1)
        new = run[:, 1] >= self.confirm
        if new.any():
            self.faulty[new] = k[new]
            self.detected_at[new] = t
        # adaptation of the isolated rotor's efficiency
        r = np.flatnonzero(self.faulty >= 0)
        if r.size:
            kk = self.faulty[r]
            Tk = np.maximum(T[r, kk], 1e-3)
            self.eta[r, kk] = np.clip(self.eta[r, kk] + self.gain * s[r, kk] / Tk, 0.05, 1.0)

    def get_state(self):
        return self.eta.copy(), self.faulty.copy(), self.detected_at.copy(), self._run.copy()

    def set_state(self, state) -> None:
        self.eta[:], self.faulty[:], self.detected_at[:], self._run[:] = state
