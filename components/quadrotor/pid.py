"""PID baseline: cascaded position and attitude PID of one quadrotor."""

from __future__ import annotations

import numpy as np
from hycosim.automaton.block import Block
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.validate import as_array, positive_int

from ..control.pid import PID

__all__ = ["AttitudePID", "PositionPID"]


class _PIDBlock(Block):
    """Ports of one agent (vectors) or of N agents ((N, k) rows); PID state rollback."""

    pid: PID

    def __init__(self, name: str, inputs: dict, outputs: dict, dt: float,
                 instances: int | None):
        if instances is not None:
            inputs, outputs = ({p: (instances, k) for p, k in d.items()}
                               for d in (inputs, outputs))
        super().__init__(name, inputs, outputs, feedthrough=True, period=dt)

    def initialize(self, t0: float) -> None:
        self.pid.reset()

    def get_state(self):
        return self.pid.get_state()

    def set_state(self, state) -> None:
        self.pid.set_state(state)


class AttitudePID(_PIDBlock):
    """Inner loop: ``attitude_ref`` (3), ``state`` (12) -> ``torque`` (3),
    rates taken from the state. Default gains place the attitude poles of
    ``I e'' = tau`` at about 15 rad/s, damping 0.8 (``omega`` and ``zeta`` may
    also be given per axis, as 3 numbers). ``instances = N`` serves N agents
    ((N, k) ports); with ``groups`` (tuning groups: the agents of each, in order)
    ``omega`` and ``zeta`` may be lists of one value (or 3) per group."""

    def __init__(self, name: str, inertia, dt: float, *, omega: float | np.ndarray = 15.0,
                 zeta: float | np.ndarray = 0.8,
                 ki_ratio: float = 0.5, torque_max=None, instances: int | None = None,
                 groups=None):
        super().__init__(name, {"attitude_ref": 3, "state": 12}, {"torque": 3}, dt, instances)
        I = as_array("inertia", inertia, (3,))
        if groups is None:
            kp, kd = I * omega ** 2, 2.0 * zeta * omega * I
            ki = kp * ki_ratio
        else:  # each group's gains as a lone block computes them, one row per agent
            from hycosim.components.control.groups import TuningGroups

            tg = TuningGroups(groups, positive_int("instances", instances))
            # a list or tuple holds one value per group; anything else is every group's
            ws, zs = ([v] * len(tg) if not isinstance(v, (list, tuple)) else list(v)
                      for v in (omega, zeta))
            if not len(ws) == len(zs) == len(tg):
                raise ParameterError(f"`omega` and `zeta` need one value per tuning group "
                                     f"({len(tg)}); got {len(ws)} and {len(zs)}.")
            pairs = list(zip(ws, zs, strict=True))
            rows = [(I * w ** 2, 2.0 * z * w * I) for w, z in pairs]
            kp = np.repeat(np.array([np.broadcast_to(r[0], (3,)) for r in rows]), groups, axis=0)
            kd = np.repeat(np.array([np.broadcast_to(r[1], (3,)) for r in rows]), groups, axis=0)
            ki = np.repeat(np.array([np.broadcast_to(r[0] * ki_ratio, (3,)) for r in rows]),
                           groups, axis=0)
        tmax = None if torque_max is None else as_array("torque_max", torque_max, (3,))
        self.pid = PID(kp, ki, kd, dt, u_min=None if tmax is None else -tmax,
                       u_max=tmax, instances=instances)

    def output(self, t: float) -> None:
        x = self.u["state"]
        err = self.u["attitude_ref"]
        ang = x[..., 6:9]
        # Wrap the yaw error so a reference near +-pi does not command a full turn.
        ref = ang + np.angle(np.exp(1j * (err - ang)))
        self.y["torque"] = self.pid(ref, ang, x[..., 9:12])


class PositionPID(_PIDBlock):
    """Outer loop: ``reference`` (9: position, velocity, acceleration) and
    ``state`` (12) -> desired ``accel`` (3) for the position layer; PID on the
    position error plus the reference's acceleration as feed-forward.

    Default gains put the three poles of the double integrator with PID,
    ``s^3 + kd s^2 + kp s + ki``, at ``-1.2`` (x, y) and ``-2`` (z): a fast
    integral (constant disturbances are rejected within seconds) at the price
    of some overshoot from the controller's zeros. ``instances = N`` serves N
    agents ((N, k) ports, each its own reference)."""

    def __init__(self, name: str, dt: float, *, kp=(4.32, 4.32, 12.0), ki=(1.728, 1.728, 8.0),
                 kd=(3.6, 3.6, 6.0), accel_max=(5.0, 5.0, 5.0), instances: int | None = None):
        super().__init__(name, {"reference": 9, "state": 12}, {"accel": 3}, dt, instances)
        amax = as_array("accel_max", accel_max, (3,))
        self.pid = PID(kp, ki, kd, dt, u_min=-amax, u_max=amax, instances=instances)

    def output(self, t: float) -> None:
        r, x = self.u["reference"], self.u["state"]
        # Derivative term on the velocity error: -kd (v - v_ref).
        a = self.pid(r[..., 0:3], x[..., 0:3], x[..., 3:6] - r[..., 3:6])
        self.y["accel"] = a + r[..., 6:9]
