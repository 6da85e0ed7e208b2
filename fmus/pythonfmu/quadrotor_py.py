"""The D1 quadrotor plant written in Python and exported as an FMI 2.0
co-simulation FMU with pythonfmu (the other direction: hycosim's own Python
model as an FMU any FMI tool can load).

Build it with ``python -m fmus.pythonfmu_build`` (needs ``pip install
'hycosim[pythonfmu]'``); the FMU runs hycosim's ``fleet_dynamics`` and ``rk4``,
so the Python environment that loads it must have hycosim installed.
"""

from hycosim.components.quadrotor.constants import DEFAULTS
from hycosim.components.quadrotor.constants import STATE_NAMES as STATES
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class QuadrotorPy(Fmi2Slave):
    author = "hycosim"
    description = "hycosim D1 quadrotor plant (Python, via pythonfmu)"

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
        for name in STATES:  # initial state, named differently from our C FMU on purpose
            setattr(self, f"init_{name}", 0.0)
            self.register_variable(Real(f"init_{name}", causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))

    def exit_initialization_mode(self):
        self._set_state([getattr(self, f"init_{name}") for name in STATES])

    def _state(self) -> list:
        """The state in hycosim's units (m, m/s, rad, rad/s), from the outputs."""
        return [getattr(self, n) for n in STATES]

    def _set_state(self, x) -> None:
        """Publish the state ``x`` (hycosim's units) on the outputs."""
        for n, v in zip(STATES, x, strict=True):
            setattr(self, n, float(v))

    def do_step(self, current_time, step_size):
        import numpy as np
        from hycosim.automaton.integrate import rk4
        from hycosim.components.quadrotor.plant import QuadrotorParams, fleet_dynamics, mix

        P = QuadrotorParams(self.m, self.Ixx, self.Iyy, self.Izz, self.l, self.C, self.t_max,
                            self.g)
        T = np.clip([self.T1, self.T2, self.T3, self.T4], 0.0, self.t_max)
        f_t, tau = mix(T, P)
        x = rk4(lambda t, x: fleet_dynamics(x, f_t, tau, P), current_time,
                np.array(self._state()), step_size, 1)
        self._set_state(x)
        return True
