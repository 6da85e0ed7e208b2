"""The position layer (D2): desired acceleration -> thrust and desired attitude.

Thrust by eq. (18), theta_d by eq. (19), phi_d by the exact inversion of
(12)-(14) (the paper's eq. (20) is garbled), the tilt limited to 30 deg
(Assumption 2), the thrust kept inside the range the rotors can give with
torque margin, and an optional disturbance observer (Assumption 5).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from hycosim.automaton.block import Block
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
from hycosim.automaton.validate import in_range, positive_float, positive_int

from ..native import MATH_H
from .native import SOURCE_DIR
from .plant import QuadrotorParams, hover_thrust

__all__ = ["attitude_from_acceleration", "limit_acceleration", "PositionKernel", "PositionLayer",
           "PositionTwin", "LIBRARY"]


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


class PositionKernel:
    """The position layer's arithmetic for N agents in numpy: the reference (and the
    fallback) of its compiled twin (:class:`PositionTwin`).

    Parameters are fixed when it is built (``params`` of the vehicle, the thrust range
    ``f_range`` (N), ``max_tilt`` (rad), the observer ``bandwidth`` (rad/s or None)).
    """

    def __init__(self, N: int, params: QuadrotorParams, f_range: tuple[float, float],
                 max_tilt: float, bandwidth: float | None):
        self.N, self.params, self.f_range = N, params, f_range
        self.max_tilt, self.bandwidth = max_tilt, bandwidth

    def output(self, accel, state, d_hat: np.ndarray, psi: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``f_t`` (N, 1), the attitude reference (N, 3) and the limited acceleration
        (N, 3) for the desired ``accel`` (N, 3), the ``state`` (N, 12), the disturbance
        estimate ``d_hat`` (N, 3) and the yaw reference ``psi``."""
        N, P = self.N, self.params
        x = state.reshape(N, 12)
        g = P.g
        # limit_acceleration and attitude_from_acceleration, for all agents at once
        a = accel.reshape(N, 3) - d_hat
        a3 = np.maximum(a[:, 2] + g, self.f_range[0] / P.m)
        horiz = np.hypot(a[:, 0], a[:, 1])
        hmax = a3 * math.tan(self.max_tilt)
        scale = np.where(horiz > hmax, hmax / np.where(horiz > 0, horiz, 1.0), 1.0)
        ax, ay, az = a[:, 0] * scale, a[:, 1] * scale, a3 - g
        a3 = az + g  # as the inversion sees the limited acceleration
        psi_x = x[:, 8]
        c, s = np.cos(psi_x), np.sin(psi_x)
        a1, a2 = ax * c + ay * s, ax * s - ay * c
        theta = np.arctan2(a1, a3)
        phi = np.arctan2(a2, np.hypot(a1, a3))
        f_t = P.m * a3 / (np.cos(phi) * np.cos(theta))
        f_t = np.minimum(np.maximum(f_t, self.f_range[0]), self.f_range[1])
        att = np.empty((N, 3))
        att[:, 0], att[:, 1], att[:, 2] = phi, theta, psi
        cmd = np.empty((N, 3))
        cmd[:, 0], cmd[:, 1], cmd[:, 2] = ax, ay, az
        return f_t[:, None], att, cmd

    def model_accel(self, x: np.ndarray, f_t: np.ndarray) -> np.ndarray:
        """The acceleration (N, 3) thrust ``f_t`` (N,) gives at the attitude of ``x``."""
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

    def observe(self, state, f_t: np.ndarray, prev, d_hat: np.ndarray, h: float):
        """The disturbance observer's step: ``(d_hat, prev)`` after the step from the
        ``state`` (N, 12), the thrust ``f_t`` (N,) of the last output and ``prev``
        (velocity and predicted acceleration of the step before, or None)."""
        x = state.reshape(self.N, 12)
        v = x[:, 3:6].copy()
        if prev is not None:
            if self.bandwidth is None:  # the block observes only with one (its do_step)
                from hycosim.automaton.exceptions import ParameterError
                raise ParameterError("`bandwidth`: the observer needs a bandwidth; got None.")
            v_prev, a_pred = prev
            residual = (v - v_prev) / h - a_pred
            d_hat = d_hat + (1.0 - math.exp(-self.bandwidth * h)) * (residual - d_hat)
        return d_hat, (v, self.model_accel(x, f_t))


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
        The compiled kernel (:class:`PositionTwin`) or the numpy one
        (:class:`PositionKernel`). The parameters are fixed once built.
    """

    params, max_tilt, f_range, bandwidth = Frozen(), Frozen(), Frozen(), Frozen()

    def __init__(self, name: str, params: QuadrotorParams | None = None, *,
                 max_tilt: float = math.radians(30.0), thrust_range=(0.5, 1.2),
                 observer_bandwidth: float | None = None, instances: int | None = None,
                 kernel: str = "auto"):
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
            from hycosim.automaton.exceptions import ParameterError
            raise ParameterError(f"`thrust_range` must be (lo, hi) with 0 < lo < 1 < hi; "
                                 f"got {thrust_range!r}.")
        self.f_range = (lo * hover_thrust(self.params), hi * hover_thrust(self.params))
        self.bandwidth = None if observer_bandwidth is None else \
            positive_float("observer_bandwidth", observer_bandwidth)
        self._k = accelerate("position", kernel, PositionKernel(
            N, self.params, self.f_range, self.max_tilt, self.bandwidth))
        self.d_hat = np.zeros((N, 3))
        self._f_t = np.zeros(N)
        self._prev: tuple[np.ndarray, np.ndarray] | None = None  # (velocity, predicted accel)

    def initialize(self, t0: float) -> None:
        self.d_hat = np.zeros((self.N, 3))
        self._prev = None

    def output(self, t: float) -> None:
        u = self.u
        f_t, att, cmd = self._k.output(u["accel"], u["state"], self.d_hat, u["psi_ref"][0])
        self._f_t = f_t[:, 0]
        y, d_hat = self.y, self.d_hat.copy()
        if self.batched:
            y["f_t"], y["attitude_ref"], y["accel_cmd"], y["disturbance_estimate"] = \
                f_t, att, cmd, d_hat
        else:
            y["f_t"], y["attitude_ref"], y["accel_cmd"], y["disturbance_estimate"] = \
                f_t[0], att[0], cmd[0], d_hat[0]

    def get_state(self):
        prev = None if self._prev is None else (self._prev[0].copy(), self._prev[1].copy())
        return self.d_hat.copy(), prev, self._f_t.copy()

    def set_state(self, state) -> None:
        d_hat, prev, f_t = state
        self.d_hat, self._f_t = d_hat.copy(), f_t.copy()
        self._prev = None if prev is None else (prev[0].copy(), prev[1].copy())

    def do_step(self, t: float, h: float) -> None:
        if self.bandwidth is not None:
            self.d_hat, self._prev = self._k.observe(self.u["state"], self._f_t, self._prev,
                                                     self.d_hat, h)

    def native_plan(self, h: float):
        """The layer's part in a native step (:mod:`automaton.chain`): its compiled output
        and observer (a fleet block, compiled kernel only)."""
        if not self.batched or not isinstance(self._k, PositionTwin):
            return None
        return self._k.plan(self, h)


#: The compiled position layer (``position.c``): its two entry points.
LIBRARY = Library("position", [Path(__file__).resolve().parent / "position.c"], [
    Signature("k_position_output", """
        int N; const double *accel; const double *state; const double *d_hat;
        const double *p; double *f_t; double *att; double *cmd"""),
    Signature("k_position_observer", """
        int N; int has_prev; const double *state; const double *f_t; const double *v_prev;
        const double *a_pred; const double *d_hat; const double *p; double *v_out;
        double *a_out; double *d_out"""),
], [MATH_H, SOURCE_DIR / "trig_lanes.h"])


class PositionTwin(Twin):
    """:class:`PositionKernel` in C (``position.c``)."""

    def __init__(self, ref: PositionKernel, lib) -> None:
        super().__init__(ref, lib, LIBRARY)
        N, p = ref.N, ref.params
        b = self._in = Buffers(accel=(N, 3), state=(N, 12), d_hat=(N, 3), f_t=(N,),
                               v_prev=(N, 3), a_pred=(N, 3),
                               par=np.array([p.m, p.g, *ref.f_range, math.tan(ref.max_tilt),
                                             0.0]), obs=(4,))
        self._out = tuple(Buffers(f_t=(N, 1), att=(N, 3), cmd=(N, 3)) for _ in range(2))
        self._calls = [self.bind(
            "k_position_output", N=N, accel=b.accel, state=b.state, d_hat=b.d_hat, p=b.par,
            f_t=o.f_t, att=o.att, cmd=o.cmd) for o in self._out]
        # In place: the kernel reads each entry of v_prev, a_pred, d_hat before it
        # overwrites it.
        self._observe = self.bind(
            "k_position_observer", N=N, has_prev=0, state=b.state, f_t=b.f_t, v_prev=b.v_prev,
            a_pred=b.a_pred, d_hat=b.d_hat, p=b.obs, v_out=b.v_prev, a_out=b.a_pred,
            d_out=b.d_hat)
        self._flip = 0

    def output(self, accel, state, d_hat, psi):
        b = self._in
        self._flip ^= 1
        o = self._out[self._flip]
        b.accel[...] = accel  # (N, 3), or (3,) broadcast into N = 1
        b.state[...] = state
        if d_hat is not b.d_hat:  # else the observer's buffer already
            b.d_hat[...] = d_hat
        b.par[5] = psi
        self._calls[self._flip]()
        return o.f_t, o.att, o.cmd

    def plan(self, blk: PositionLayer, h: float):
        """The native step of ``blk`` (:class:`automaton.chain.Plan`): outputs in buffer
        f0 ^ 1 ^ p at phase p; the observer in place (its estimate copied out with the
        outputs, as the block's own copy is)."""
        from hycosim.automaton.chain import Op, Plan, copy_op

        b = self._in
        f0 = self._flip
        if blk.d_hat is not b.d_hat:
            b.d_hat[...] = blk.d_hat
            blk.d_hat = b.d_hat
        observer = blk.bandwidth is not None
        if observer:
            if blk._prev is None or blk._prev[0] is not b.v_prev:
                return None  # (the observer runs from the first step on: never here)
            p = self.reference.params
            b.obs[:] = (p.m, p.g, 1.0 - math.exp(-self.reference.bandwidth * h), h)
            self._observe.args.has_prev = 1
        est = (np.zeros_like(b.d_hat), np.zeros_like(b.d_hat))  # disturbance_estimate

        def flip(q: int) -> int:
            return f0 ^ 1 ^ q

        def sync(phase: int) -> None:
            self._flip = flip(phase)
            o = self._out[flip(phase)]
            blk._f_t = o.f_t[:, 0]
            blk.y["f_t"], blk.y["attitude_ref"], blk.y["accel_cmd"] = o.f_t, o.att, o.cmd
            blk.y["disturbance_estimate"] = est[phase]
            if observer:
                blk._prev = (b.v_prev, b.a_pred)

        outs = tuple({"f_t": self._out[flip(q)].f_t, "attitude_ref": self._out[flip(q)].att,
                      "accel_cmd": self._out[flip(q)].cmd, "disturbance_estimate": est[q]}
                     for q in (0, 1))
        ops = tuple([Op(self._calls[flip(q)]), copy_op(b.d_hat, est[q])] for q in (0, 1))
        steps = tuple([copy_op(self._out[flip(q)].f_t, b.f_t), Op(self._observe)]
                      if observer else [] for q in (0, 1))
        return Plan({"accel": [b.accel], "state": [b.state], "psi_ref": [b.par[5:6]]}, outs,
                    ops, steps, sync=sync)

    def observe(self, state, f_t, prev, d_hat, h):
        b = self._in
        b.state[...] = state
        b.f_t[...] = f_t
        if d_hat is not b.d_hat:
            b.d_hat[...] = d_hat
        if prev is not None and prev[0] is not b.v_prev:  # after set_state
            b.v_prev[...] = prev[0]
            b.a_pred[...] = prev[1]
        if b.obs[3] != h:
            p = self.reference.params
            b.obs[:] = (p.m, p.g, 1.0 - math.exp(-self.reference.bandwidth * h), h)
        self._observe.args.has_prev = prev is not None
        self._observe()
        return b.d_hat, (b.v_prev, b.a_pred)


def _selftest() -> None:
    """A fresh build against numpy: saturated and tilt-limited commands, yaw wrapping
    both ways, the observer (:func:`~hycosim.automaton.native.agree`)."""
    rng = np.random.default_rng(1)
    n = 4

    def state():
        x = rng.normal(0, 0.5, (n, 12))
        x[:, 8] = rng.uniform(-3 * np.pi, 3 * np.pi, n)  # yaw wraps both ways
        return x

    agree(lambda k: PositionLayer("l", instances=n, observer_bandwidth=5.0, kernel=k),
          lambda k: {"accel": rng.normal(0, 6.0, (n, 3)), "state": state(),
                     "psi_ref": np.array([rng.uniform(-1, 1)])}, 10, after=lambda b: b.d_hat)


register("position", LIBRARY, ["k_position_output", "k_position_observer"],
         "hycosim.components.quadrotor.position.PositionKernel", twin=PositionTwin,
         selftest=_selftest)
