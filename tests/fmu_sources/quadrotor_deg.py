"""A test FMU: hycosim's D1 quadrotor (``fmus/pythonfmu/quadrotor_py.py``) exchanging
its angles in degrees and its angle rates in deg/s, its initial state too. The
test that builds it declares those units in the modelDescription (pythonfmu writes
none), so a master that honours the declared units flies it like the radian FMU."""

import math

from hycosim.components.quadrotor.constants import STATE_NAMES as STATES
from hycosim.fmus.pythonfmu.quadrotor_py import QuadrotorPy

#: Per state: the factor from hycosim's unit (m, m/s, rad, rad/s) to this FMU's.
_TO_FMU = [1.0] * 6 + [180.0 / math.pi] * 6


class QuadrotorDeg(QuadrotorPy):  # pythonfmu builds the deepest Fmi2Slave subclass
    author = "hycosim tests"
    description = "hycosim D1 quadrotor plant, angles in deg and rates in deg/s"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._x = [0.0] * 12  # the state in SI units

    def exit_initialization_mode(self):
        self._set_state([getattr(self, f"init_{n}") / f
                         for n, f in zip(STATES, _TO_FMU, strict=True)])

    def _state(self) -> list:
        return self._x

    def _set_state(self, x) -> None:
        self._x = [float(v) for v in x]
        for n, v, f in zip(STATES, self._x, _TO_FMU, strict=True):
            setattr(self, n, v * f)
