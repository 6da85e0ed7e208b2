"""The quadrotor's names and default numbers, written once (pure data: importing this module
loads nothing else).

Every place that needs them, the Python plant (:class:`~components.quadrotor.plant.
QuadrotorParams`), the scenario schema, our quadrotor FMU's variable table and the exported
controller FMU's ports, reads them from here.
"""

from __future__ import annotations

__all__ = ["STATE_NAMES", "STATE_UNITS", "PARAMETERS", "DEFAULTS"]

#: The 12 states of D1, in order: position, velocity, Euler angles, their rates.
STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "dphi", "dtheta", "dpsi")
#: Their units.
STATE_UNITS = ("m",) * 3 + ("m/s",) * 3 + ("rad",) * 3 + ("rad/s",) * 3

#: The physical parameters ``(name, default, unit, description)``: the PX4 x500 Gazebo model
#: (PX4-Autopilot ``Tools/simulation/gz/models``): ``x500_base/model.sdf`` gives the mass
#: 2.0 kg (also the paper's mass) and the inertia 0.021667 / 0.021667 / 0.040 kg m^2;
#: ``x500/model.sdf`` gives the rotors at (+-0.174, +-0.174) m, so an arm of 0.246 m,
#: ``momentConstant`` 0.016 m (our ``C``), and ``motorConstant`` 8.54858e-6 N s^2 with
#: ``maxRotVelocity`` 1000 rad/s, so 8.55 N per rotor.
PARAMETERS = (("m", 2.0, "kg", "mass"), ("Ixx", 0.021667, "kg.m2", "roll inertia"),
              ("Iyy", 0.021667, "kg.m2", "pitch inertia"),
              ("Izz", 0.040, "kg.m2", "yaw inertia"), ("l", 0.246, "m", "arm length"),
              ("C", 0.016, "m", "yaw moment per unit thrust"),
              ("t_max", 8.55, "N", "maximum thrust per rotor"),
              ("g", 9.81, "m/s2", "gravity"))
#: ``name -> default`` of :data:`PARAMETERS`.
DEFAULTS = {name: value for name, value, _, _ in PARAMETERS}
