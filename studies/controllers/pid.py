"""``controller.kind = "pid"``: the cascaded PID baseline, a position PID per slot (no
graph) around the attitude PID, table ``[controller.pid]``."""

from __future__ import annotations

from dataclasses import dataclass

from ._registry import Architecture, Context, Knob, register
from .pid_attitude import AttitudePIDSettings, attitude_pid

__all__ = ["CascadeSettings"]


@dataclass(frozen=True)
class CascadeSettings(AttitudePIDSettings):
    """``[controller.pid]``: the cascade's attitude PID (as ``[controller.pid-attitude]``);
    the position PID keeps its own gains."""


def _block(ctx: Context, name: str, instances: int | None):
    return attitude_pid(ctx, name, instances, "pid")


register(Architecture(
    "pid", CascadeSettings, _block, label="PID cascade", style=("C5", "P"), uses=("tube",),
    outer="position-pid", feedback="attitude", command="torque", rate_bound=False,
    classical=True, groups=True, doc="the cascaded PID (its own position PID per slot)",
    space=(Knob("controller.pid.omega", 5.0, 40.0, log=True),),
    legacy={"pid_tuning": "tuning", "pid_omega": "omega"}))
