"""A test FMU: hycosim's D1 quadrotor (as ``fmus/pythonfmu/quadrotor_py.py``) exchanging
its angles in degrees and its angle rates in deg/s, its initial state too. The
test that builds it declares those units in the modelDescription (pythonfmu writes
none), so a master that honours the declared units flies it like the radian FMU."""

import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

from components.quadrotor.constants import DEFAULTS
from components.quadrotor.constants import STATE_NAMES as STATES

#: Per state: the factor from hycosim's unit (m, m/s, rad, rad/s) to this FMU's.
_TO_FMU = [1.0] * 6 + [180.0 / math.pi] * 6


class QuadrotorDeg(Fmi2Slave):
    author = "hycosim tests"
    description = "hycosim D1 quadrotor plant, angles in deg and rates in deg/s"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name in STATES:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.output))
        for i in range(1, 5):
            setattr(self, f"T{i}", 0.0)
            self.register_variable(Real(f"T{i}", causality=Fmi2Causality.input))
        for name, value in DEFAULTS.items():
            setattr(self, name, value)
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))
        for name in STATES:
            setattr(self, f"init_{name}", 0.0)
            self.register_variable(Real(f"init_{name}", causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))
        self._x = [0.0] * 12  # the state in SI units

    def exit_initialization_mode(self):
        self._x = [getattr(self, f"init_{n}") / f for n, f in zip(STATES, _TO_FMU, strict=True)]
        self._publish()

    def _publish(self):
        for n, v, f in zip(STATES, self._x, _TO_FMU, strict=True):
            setattr(self, n, v * f)

    def do_step(self, current_time, step_size):
        import numpy as np

        from automaton.integrate import rk4
        from components.quadrotor.plant import QuadrotorParams, fleet_dynamics, mix

        P = QuadrotorParams(self.m, self.Ixx, self.Iyy, self.Izz, self.l, self.C, self.t_max,
                            self.g)
        T = np.clip([self.T1, self.T2, self.T3, self.T4], 0.0, self.t_max)
        f_t, tau = mix(T, P)
        x = rk4(lambda t, x: fleet_dynamics(x, f_t, tau, P), current_time,
                np.array(self._x), step_size, 1)
        self._x = [float(v) for v in x]
        self._publish()
        return True
