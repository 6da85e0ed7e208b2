"""A discrete PID controller block for any plant, one or many (N instances).

The textbook form with setpoint weighting, a filtered derivative and anti-windup
(Astrom & Hagglund, *Advanced PID Control*, ch. 3; Astrom & Wittenmark,
*Computer-Controlled Systems*, sec. 8.6), discretised with the block's period h::

    P_k = kp (b r_k - y_k)
    D_k = ad D_{k-1} + bd ((c r_k - y_k) - (c r_{k-1} - y_{k-1}))    ad = Tf / (Tf + h)
                                                                      bd = kd / (Tf + h)
    v_k = P_k + I_k + D_k,        u_k = clip(v_k, u_min, u_max)
    I_{k+1} = I_k + ki h (r_k - y_k) + (h / Tt) (u_k - v_k)          (back-calculation)

The derivative is a backward difference through a first-order filter of time constant
``Tf`` (``Tf = 0``: the plain backward difference); the integral is forward Euler, so u_k
depends on the error at t_k only through P and D (the block has direct feedthrough). At the
first sample the derivative's previous values are the current ones (no derivative kick at
start-up). Without limits the block is the linear controller
``U = Cr(z) R - Cy(z) Y`` with ``Cr = kp b + ki h / (z - 1) + c bd (z - 1) / (z - ad)`` and
``Cy = kp + ki h / (z - 1) + bd (z - 1) / (z - ad)``, which the tests check against
python-control.
"""

from __future__ import annotations

import numpy as np
from hycosim.automaton.block import Block
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.validate import as_array, nonnegative_float, positive_float, positive_int

__all__ = ["PIDController", "ANTI_WINDUP"]

#: the anti-windup schemes: ``back-calculation`` (the integrator is driven back by
#: ``(u - v) / Tt`` while the output saturates), ``clamping`` (conditional integration: it
#: is frozen on an axis while that axis saturates in the direction of its error), ``none``
ANTI_WINDUP = ("back-calculation", "clamping", "none")


class PIDController(Block):
    """A discrete PID with setpoint weights, derivative filter and anti-windup.

    Ports: inputs ``r`` (reference) and ``y`` (measurement), output ``u``, each of size k
    (``axes``), or (N, k) with ``instances=N``: one call serves N plants, each instance with
    its own integrator and filter state.

    Parameters
    ----------
    name : str
    kp, ki, kd : float or array (k,)
        Proportional, integral and derivative gains (``u = kp e + ki int(e) + kd de/dt``).
    period : float
        The sample time h (s); the block is discrete.
    b, c : float or array (k,)
        Setpoint weights of the proportional and the derivative term (``b = 1, c = 0``:
        the derivative acts on the measurement alone, no kick on a reference step).
    Tf : float
        Time constant (s) of the derivative's first-order filter, ``>= 0``; default
        ``h`` (about the filter ``Td / N`` with N of 5-20 for the usual tunings).
    u_min, u_max : float or array (k,), optional
        Output limits (default none).
    anti_windup : {'back-calculation', 'clamping', 'none'}
        See :data:`ANTI_WINDUP`; it only acts when a limit is given.
    Tt : float, optional
        The back-calculation's tracking time (s); default ``sqrt(Ti Td)`` with
        ``Ti = kp / ki`` and ``Td = kd / kp`` (Astrom & Hagglund's rule), ``Ti`` without a
        derivative, ``h`` when neither is defined.
    axes : int, optional
        k; default the size of the gains (1 for scalars).
    instances : int, optional
        N for a fleet ((N, k) ports); None for one plant.
    """

    def __init__(self, name: str, kp, ki=0.0, kd=0.0, *, period: float, b=1.0, c=0.0,
                 Tf: float | None = None, u_min=None, u_max=None,
                 anti_windup: str = "back-calculation", Tt: float | None = None,
                 axes: int | None = None, instances: int | None = None):
        h = positive_float("period", period)
        given = {"kp": kp, "ki": ki, "kd": kd, "b": b, "c": c}
        sizes = {np.size(v) for v in given.values()} - {1}
        if axes is None:
            if len(sizes) > 1:
                raise ParameterError(f"`kp`, `ki`, `kd`, `b` and `c` must be scalars or of one "
                                     f"size k; got sizes {sorted(sizes)}.")
            axes = sizes.pop() if sizes else 1
        k = positive_int("axes", axes)

        def vec(param: str, v) -> np.ndarray:
            a = as_array(param, v)
            if a.size not in (1, k):
                raise ParameterError(f"`{param}` must be a scalar or of size axes = {k}; got "
                                     f"size {a.size}.")
            return np.broadcast_to(a.reshape(-1), (k,)).copy()

        self.kp, self.ki, self.kd = vec("kp", kp), vec("ki", ki), vec("kd", kd)
        self.b, self.c = vec("b", b), vec("c", c)
        if anti_windup not in ANTI_WINDUP:
            raise ParameterError(f"`anti_windup` must be one of {list(ANTI_WINDUP)}; got "
                                 f"{anti_windup!r}.")
        self.anti_windup = anti_windup
        self.u_min = np.full(k, -np.inf) if u_min is None else vec("u_min", u_min)
        self.u_max = np.full(k, np.inf) if u_max is None else vec("u_max", u_max)
        if np.any(self.u_min >= self.u_max):
            raise ParameterError(f"`u_min` must be below `u_max` on every axis; got "
                                 f"{self.u_min.tolist()} and {self.u_max.tolist()}.")
        self.Tf = h if Tf is None else nonnegative_float("Tf", Tf)
        self.ad = self.Tf / (self.Tf + h)
        self.bd = self.kd / (self.Tf + h)
        if Tt is None:
            with np.errstate(divide="ignore", invalid="ignore"):
                Ti = np.where(self.ki > 0, self.kp / np.where(self.ki > 0, self.ki, 1.0), 0.0)
                Td = np.where(self.kp > 0, self.kd / np.where(self.kp > 0, self.kp, 1.0), 0.0)
            tt = np.where(Td > 0, np.sqrt(Ti * Td), Ti)
            self.Tt = np.where(tt > 0, tt, h)
        else:
            self.Tt = np.full(k, positive_float("Tt", Tt))
        self.h = h
        self.batched = instances is not None
        self.N = positive_int("instances", instances) if self.batched else 1
        self.k = k
        port = (self.N, k) if self.batched else k
        super().__init__(name, {"r": port, "y": port}, {"u": port}, feedthrough=True,
                         period=h)
        self.I = np.zeros((self.N, k))
        self.D = np.zeros((self.N, k))
        self._s_prev: np.ndarray | None = None  # c r - y at the previous sample
        self._pending: tuple[np.ndarray, ...] | None = None
        self._limited = bool(np.isfinite(self.u_min).any() or np.isfinite(self.u_max).any())

    def initialize(self, t0: float) -> None:
        self.I[:] = 0.0
        self.D[:] = 0.0
        self._s_prev = None
        self._pending = None

    def output(self, t: float) -> None:
        R = self.u["r"].reshape(self.N, self.k)
        Y = self.u["y"].reshape(self.N, self.k)
        s = self.c * R - Y
        prev = s if self._s_prev is None else self._s_prev
        D = self.ad * self.D + self.bd * (s - prev)
        v = self.kp * (self.b * R - Y) + self.I + D
        u = np.minimum(np.maximum(v, self.u_min), self.u_max) if self._limited else v
        # the state advances in do_step, once per sample, from what this sample computed
        self._pending = (D, s, v, u, R - Y)
        self.y["u"] = u if self.batched else u[0]

    def do_step(self, t: float, h: float) -> None:
        if self._pending is None:
            return
        D, s, v, u, e = self._pending
        self.D, self._s_prev = D, s
        dI = self.ki * self.h * e
        if self._limited and self.anti_windup == "back-calculation":
            dI = dI + (self.h / self.Tt) * (u - v)
        elif self._limited and self.anti_windup == "clamping":
            winding = ((v > self.u_max) & (e > 0)) | ((v < self.u_min) & (e < 0))
            dI = np.where(winding, 0.0, dI)
        self.I = self.I + dI
        self._pending = None

    def get_state(self):
        return (self.I.copy(), self.D.copy(),
                None if self._s_prev is None else self._s_prev.copy())

    def set_state(self, state) -> None:
        I, D, s_prev = state
        self.I, self.D = np.array(I, dtype=float), np.array(D, dtype=float)
        self._s_prev = None if s_prev is None else np.array(s_prev, dtype=float)
        self._pending = None
