"""The quadrotor agent: rigid-body plant, rotor mixer with faults, position
layer, disturbance sources, the attitude controllers (adapters on
:mod:`components.control`), the attitude NMPC, the PID baseline and the FMU
fleet wiring."""
