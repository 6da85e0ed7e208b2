"""The position layer (D2): desired acceleration -> thrust and desired attitude.

Thrust by eq. (18), theta_d by eq. (19), phi_d by the exact inversion of
(12)-(14) (the paper's eq. (20) is garbled), the tilt limited to 30 deg
(Assumption 2), the thrust kept inside the range the rotors can give with
torque margin, and an optional disturbance observer (Assumption 5).
"""

from __future__ import annotations

import math

import numpy as np

from automaton.block import Block
from automaton.validate import in_range, positive_float, positive_int

from ..native import Buffers, Call, choose
from .plant import QuadrotorParams, hover_thrust

__all__ = ["attitude_from_acceleration", "limit_acceleration", "PositionLayer"]


def attitude_from_acceleration(accel, psi: float, params: QuadrotorParams
                               ) -> tuple[float, float, float]:
    """Return ``(f_t, phi_d, theta_d)`` that produce the acceleration ``accel`` (3,).

    With ``a1 = ax cos psi + ay sin psi``, ``a2 = ax sin psi - ay cos psi`` and
    ``a3 = az + g``: ``theta_d = atan(a1 / a3)`` (eq. 19), ``phi_d = atan2(a2,
    sqrt(a1^2 + a3^2))``, ``f_t = m a3 / (cos phi_d cos theta_d)`` (eq. 18),
    which is exactly ``m * |a + g e3|``. Needs ``a3 > 0``.
    """
    ax, ay, az = (float(v) for v in accel)
    c, s = math.cos(psi), math.sin(psi)
    a1, a2, a3 = ax * c + ay * s, ax * s - ay * c, az + params.g
    theta = math.atan2(a1, a3)
    phi = math.atan2(a2, math.hypot(a1, a3))
    f_t = params.m * a3 / (math.cos(phi) * math.cos(theta))
    return f_t, phi, theta


def limit_acceleration(accel: np.ndarray, g: float, max_tilt: float,
                       min_vertical: float) -> np.ndarray:
    """Clip ``accel`` so that ``az + g >= min_vertical`` and the thrust
    direction is within ``max_tilt`` of the vertical (horizontal part scaled)."""
    a = np.array(accel, dtype=float)
    a3 = max(a[2] + g, min_vertical)
    a[2] = a3 - g
    h = math.hypot(a[0], a[1])
    hmax = a3 * math.tan(max_tilt)
    if h > hmax:
        a[:2] *= hmax / h
    return a


class PositionLayer(Block):
    """Desired acceleration -> ``f_t`` and ``attitude_ref`` [phi_d, theta_d, psi_d].

    Inputs ``accel`` (3, desired), ``state`` (12), ``psi_ref`` (1). Outputs
    ``f_t`` (1), ``attitude_ref`` (3), ``accel_cmd`` (3, after limits and
    disturbance compensation), ``disturbance_estimate`` (3). With
    ``instances = N`` every port but ``psi_ref`` (shared) holds N rows.

    Parameters
    ----------
    max_tilt : float
        Tilt limit in radians (Assumption 2: 30 deg).
    thrust_range : (float, float)
        Total thrust range as multiples of hover thrust (keeps rotor margin
        for the torques; see :func:`components.quadrotor.plant.torque_bounds`).
    observer_bandwidth : float, optional
        Bandwidth (rad/s) of the disturbance observer; ``None`` turns it off.
        The observer filters the residual between the measured acceleration
        (velocity difference) and the one the last thrust and attitude should
        have produced, and the layer subtracts the estimate.
    instances : int, optional
    kernel : {'auto', 'c', 'numpy'}
        The compiled step (:mod:`components.native`) or the numpy one.
    """

    def __init__(self, name: str, params: QuadrotorParams | None = None, *,
                 max_tilt: float = math.radians(30.0), thrust_range=(0.5, 1.2),
                 observer_bandwidth: float | None = None, instances: int | None = None,
                 kernel: str = "auto"):
        self._lib = choose(kernel)
        self.batched = instances is not None
        self.N = N = positive_int("instances", instances) if self.batched else 1

        def port(k):
            return (N, k) if self.batched else k

        super().__init__(name, {"accel": port(3), "state": port(12), "psi_ref": 1},
                         {"f_t": port(1), "attitude_ref": port(3), "accel_cmd": port(3),
                          "disturbance_estimate": port(3)}, feedthrough=True)
        self.params = params or QuadrotorParams()
        self.max_tilt = in_range("max_tilt", max_tilt, 0.0, math.radians(60.0))
        lo, hi = (float(v) for v in thrust_range)
        if not 0.0 < lo < 1.0 < hi:
            from automaton.exceptions import ParameterError
            raise ParameterError(f"`thrust_range` must be (lo, hi) with 0 < lo < 1 < hi; "
                                 f"got {thrust_range!r}.")
        self.f_range = (lo * hover_thrust(self.params), hi * hover_thrust(self.params))
        self.bandwidth = None if observer_bandwidth is None else \
            positive_float("observer_bandwidth", observer_bandwidth)
        self.d_hat = np.zeros((N, 3))
        self._f_t = np.zeros(N)
        self._prev: tuple[np.ndarray, np.ndarray] | None = None  # (velocity, predicted accel)
        if self._lib is not None:
            self._in = Buffers(accel=(N, 3), state=(N, 12), d_hat=(N, 3), f_t=(N,),
                               v_prev=(N, 3), a_pred=(N, 3),
                               par=np.array([self.params.m, self.params.g, *self.f_range,
                                           math.tan(self.max_tilt), 0.0]), obs=(4,))
            b = self._in
            self._out = tuple(Buffers(f_t=(N, 1), att=(N, 3), cmd=(N, 3)) for _ in range(2))
            self._calls = [Call(self._lib.k_position_output, N, b.accel, b.state, b.d_hat,
                                b.par, o.f_t, o.att, o.cmd) for o in self._out]
            # In place: the kernel reads each entry of v_prev, a_pred, d_hat before it
            # overwrites it.
            self._observe = Call(self._lib.k_position_observer, N, 0, b.state, b.f_t,
                                 b.v_prev, b.a_pred, b.d_hat, b.obs, b.v_prev, b.a_pred,
                                 b.d_hat)
            self._flip = 0

    def initialize(self, t0: float) -> None:
        self.d_hat = np.zeros((self.N, 3))
        self._prev = None

    def _model_accel(self, x: np.ndarray, f_t: np.ndarray) -> np.ndarray:
        c, s = np.cos(x[:, 6:9]), np.sin(x[:, 6:9])
        cph, cth, cps = c[:, 0], c[:, 1], c[:, 2]
        sph, sth, sps = s[:, 0], s[:, 1], s[:, 2]
        a = f_t / self.params.m
        out = np.empty((len(x), 3))
        sth_cph = sth * cph
        out[:, 0] = (cps * sth_cph + sps * sph) * a
        out[:, 1] = (sps * sth_cph - cps * sph) * a
        out[:, 2] = cth * cph * a - self.params.g
        return out

    def output(self, t: float) -> None:
        if self._lib is not None:
            return self._output_c()
        N, P = self.N, self.params
        x = self.u["state"].reshape(N, 12)
        g = P.g
        # limit_acceleration and attitude_from_acceleration, for all agents at once
        a = self.u["accel"].reshape(N, 3) - self.d_hat
        a3 = np.maximum(a[:, 2] + g, self.f_range[0] / P.m)
        horiz = np.hypot(a[:, 0], a[:, 1])
        hmax = a3 * math.tan(self.max_tilt)
        scale = np.where(horiz > hmax, hmax / np.where(horiz > 0, horiz, 1.0), 1.0)
        ax, ay, az = a[:, 0] * scale, a[:, 1] * scale, a3 - g
        a3 = az + g  # as the inversion sees the limited acceleration
        psi = x[:, 8]
        c, s = np.cos(psi), np.sin(psi)
        a1, a2 = ax * c + ay * s, ax * s - ay * c
        theta = np.arctan2(a1, a3)
        phi = np.arctan2(a2, np.hypot(a1, a3))
        f_t = P.m * a3 / (np.cos(phi) * np.cos(theta))
        f_t = np.minimum(np.maximum(f_t, self.f_range[0]), self.f_range[1])
        self._f_t = f_t
        att = np.empty((N, 3))
        att[:, 0], att[:, 1], att[:, 2] = phi, theta, self.u["psi_ref"][0]
        cmd = np.empty((N, 3))
        cmd[:, 0], cmd[:, 1], cmd[:, 2] = ax, ay, az
        out = {"f_t": f_t[:, None], "attitude_ref": att, "accel_cmd": cmd,
               "disturbance_estimate": self.d_hat.copy()}
        self.y.update(out if self.batched else {k: v[0] for k, v in out.items()})

    def _output_c(self) -> None:
        b, u = self._in, self.u
        self._flip ^= 1
        o = self._out[self._flip]
        b.accel[...] = u["accel"]  # (N, 3), or (3,) broadcast into N = 1
        b.state[...] = u["state"]
        if self.d_hat is not b.d_hat:  # else the observer's buffer already
            b.d_hat[...] = self.d_hat
        b.par[5] = u["psi_ref"][0]
        self._calls[self._flip]()
        self._f_t = o.f_t[:, 0]
        y, d_hat = self.y, self.d_hat.copy()
        if self.batched:
            y["f_t"], y["attitude_ref"], y["accel_cmd"], y["disturbance_estimate"] = \
                o.f_t, o.att, o.cmd, d_hat
        else:
            y["f_t"], y["attitude_ref"], y["accel_cmd"], y["disturbance_estimate"] = \
                o.f_t[0], o.att[0], o.cmd[0], d_hat[0]

    def get_state(self):
        prev = None if self._prev is None else (self._prev[0].copy(), self._prev[1].copy())
        return self.d_hat.copy(), prev, self._f_t.copy()

    def set_state(self, state) -> None:
        d_hat, prev, f_t = state
        self.d_hat, self._f_t = d_hat.copy(), f_t.copy()
        self._prev = None if prev is None else (prev[0].copy(), prev[1].copy())

    def do_step(self, t: float, h: float) -> None:
        if self.bandwidth is None:
            return
        if self._lib is not None:
            b = self._in
            b.state[...] = self.u["state"]
            b.f_t[...] = self._f_t
            if self.d_hat is not b.d_hat:
                b.d_hat[...] = self.d_hat
            if self._prev is not None and self._prev[0] is not b.v_prev:  # after set_state
                b.v_prev[...] = self._prev[0]
                b.a_pred[...] = self._prev[1]
            if b.obs[3] != h:
                b.obs[:] = (self.params.m, self.params.g, 1.0 - math.exp(-self.bandwidth * h), h)
            self._observe.a[1] = self._prev is not None
            self._observe()
            self._prev, self.d_hat = (b.v_prev, b.a_pred), b.d_hat
            return
        x = self.u["state"].reshape(self.N, 12)
        v = x[:, 3:6].copy()
        if self._prev is not None:
            v_prev, a_pred = self._prev
            residual = (v - v_prev) / h - a_pred
            self.d_hat = self.d_hat + (1.0 - math.exp(-self.bandwidth * h)) * \
                (residual - self.d_hat)
        self._prev = (v, self._model_accel(x, self._f_t))
