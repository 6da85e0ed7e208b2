"""``controller.kind = "pid-attitude"``: the consensus law with an attitude PID (D on the
measured rate, with integral) in place of the MPC family, table
``[controller.pid-attitude]``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..schema import key, nonnegative, one_of
from ._registry import Architecture, Context, Knob, register
from .tube import ancillary_weights

__all__ = ["AttitudePIDSettings", "attitude_pid", "matched_pid"]


@dataclass(frozen=True)
class AttitudePIDSettings:
    """``[controller.pid-attitude]``: the attitude PID's gains."""

    tuning: str = key("default", one_of("default", "tube"),
                      doc="poles at about 15 rad/s, damping 0.8; or the tube's ancillary LQR "
                          "gains per axis ([controller.tube])")
    omega: float = key(0.0, nonnegative, doc="the natural frequency, damping 0.8, overriding "
                       "tuning (0: by tuning)", unit="rad/s")


def matched_pid(K, inertia) -> tuple[np.ndarray, np.ndarray]:
    """The attitude PID's ``(omega, zeta)`` per axis whose proportional and derivative
    gains equal the tube's ancillary feedback ``u = K x`` (K is 3 x 6, x = [angles,
    rates]): kp = -K[a, a] = I omega^2 and kd = -K[a, 3 + a] = 2 zeta omega I, so the
    PID closes the same PD loop around the same double integrator I e'' = tau and has
    the same closed-loop bandwidth (its integral adds a slow pole and a zero).
    """
    I = np.asarray(inertia, dtype=float)  # noqa: E741 (the inertia's name in the model)
    kp, kd = -np.diag(K[:, :3]), -np.diag(K[:, 3:])
    omega = np.sqrt(kp / I)
    return omega, kd / (2.0 * omega * I)


def _tube_gain(s, m):
    """The tube's ancillary gain of ``[controller.tube]`` s (without designing the tube)."""
    from hycosim.components.control.tube import lqr_gain

    A, B = m.error_model()
    return lqr_gain(A, B, *ancillary_weights(s.lqr_q_angle, s.lqr_q_rate, s.lqr_r))


def _gains(ctx: Context, kind: str) -> dict:
    """The attitude PID's ``omega`` and ``zeta`` of ``[controller.<kind>]`` (those it
    leaves out: the block's defaults)."""
    s = ctx.settings(kind)
    gains: dict = {}
    if s.tuning == "tube":
        K = ctx.design(_tube_gain, "tube")
        gains = dict(zip(("omega", "zeta"), matched_pid(K, ctx.params.inertia), strict=True))
    if s.omega:
        gains = {"omega": s.omega}
    return gains


def attitude_pid(ctx: Context, name: str, instances: int | None, kind: str):
    """The attitude PID of the table ``[controller.<kind>]`` (one per tuning group with
    :attr:`Context.tunings`)."""
    from hycosim.components.quadrotor.pid import AttitudePID

    tau, _ = ctx.model.bounds()
    if not ctx.tunings:
        return AttitudePID(name, ctx.params.inertia, ctx.sc.dt, torque_max=tau,
                           instances=instances, **_gains(ctx, kind))
    import inspect

    default = {k: v.default for k, v in inspect.signature(AttitudePID).parameters.items()
               if k in ("omega", "zeta")}
    each = [{**default, **_gains(c, kind)} for c in ctx.tunings]
    return AttitudePID(name, ctx.params.inertia, ctx.sc.dt, torque_max=tau,
                       instances=instances, groups=ctx.group_sizes,
                       omega=[g["omega"] for g in each], zeta=[g["zeta"] for g in each])


def _block(ctx: Context, name: str, instances: int | None):
    return attitude_pid(ctx, name, instances, "pid-attitude")


register(Architecture(
    "pid-attitude", AttitudePIDSettings, _block, label="attitude PID (rate D)",
    style=("C4", "v"), uses=("tube",), feedback="attitude", command="torque",
    rate_bound=False, classical=True, groups=True,
    doc="the consensus law with an attitude PID",
    space=(Knob("controller.pid-attitude.omega", 5.0, 60.0, log=True),),
    legacy={"pid_tuning": "tuning", "pid_omega": "omega"}))
