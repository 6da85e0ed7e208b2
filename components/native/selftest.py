"""Self-tests of the components' freshly built kernel libraries against their numpy paths.

:func:`automaton.native.compile_library` runs one of these on each new build, before
the library is used: the blocks of the library are built twice (``kernel='c'`` and
``'numpy'``), driven with the same seeded inputs that make the paths branch
(saturation, tilt limits, bounds that bind, faults), and every output and state
compared (:func:`automaton.native.agree`, 1e-9 relative). A miscompiled library (a
wrong constant, a broken optimisation) fails here and is not used. They take some
tens of milliseconds; the full comparisons are in ``tests/test_kernels.py``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hycosim.automaton.native import agree

__all__ = ["fleet_selftest", "kernels_selftest"]


def kernels_selftest() -> None:
    """The position layer, attitude error, consensus law, mixer, MPC and tube controllers."""
    from hycosim.components.control.blocks import MPCController, TubeController
    from hycosim.components.control.mpc import LinearMPC
    from hycosim.components.control.tube import TubeMPC
    from hycosim.components.formation.consensus import ConsensusLaw
    from hycosim.components.formation.graph import build_topology
    from hycosim.components.quadrotor.attitude import AttitudeError, attitude_error_model
    from hycosim.components.quadrotor.mixer import Mixer, RotorFault
    from hycosim.components.quadrotor.position import PositionLayer

    rng = np.random.default_rng(1)
    n = 4

    def state():
        x = rng.normal(0, 0.5, (n, 12))
        x[:, 8] = rng.uniform(-3 * np.pi, 3 * np.pi, n)  # yaw wraps both ways
        return x

    agree(lambda k: PositionLayer("l", instances=n, observer_bandwidth=5.0, kernel=k),
          lambda k: {"accel": rng.normal(0, 6.0, (n, 3)), "state": state(),
                     "psi_ref": np.array([rng.uniform(-1, 1)])}, 10, after=lambda b: b.d_hat)
    agree(lambda k: AttitudeError("e", 0.01, instances=n, kernel=k),
          lambda k: {"state": state(), "attitude_ref": rng.normal(0, 1.0, (n, 3))}, 5)
    topo = build_topology("ring", n, [0], 1.0)
    offs = rng.normal(0, 1, (n, 3))
    agree(lambda k: ConsensusLaw("law", topo, 1.5, 2.5, offs, estimator_gain=20.0,
                                 array_ports=True, kernel=k),
          lambda k: {"state": state(), "reference": rng.normal(0, 1, 9)}, 10,
          after=lambda b: b.a_hat)
    faults = {0: [RotorFault(1, 0.6, 0.02)], 2: [RotorFault(3, 0.0, 0.03)]}
    agree(lambda k: Mixer("mix", faults=faults, motor_tau=0.02, instances=n, kernel=k),
          lambda k: {"f_t": rng.uniform(0, 40, (n, 1)), "torque": rng.normal(0, 0.5, (n, 3))},
          10)
    A, B = attitude_error_model([0.0075, 0.0075, 0.013], 0.01)
    kw: dict[str, Any] = dict(Np=6, Nc=3, Q=np.diag([100.0] * 3 + [1.0] * 3), R=0.1 * np.eye(3),
              u_min=np.full(3, -0.08), u_max=np.full(3, 0.08), du_min=np.full(3, -0.01),
              du_max=np.full(3, 0.01))
    mpc, tube = LinearMPC(A, B, **kw), TubeMPC(A, B, **kw, w_bar=np.full(6, 1e-5))
    # mostly small errors (the unconstrained path), some large (bounds active)
    agree(lambda k: MPCController("m", mpc, instances=n, period=0.01, kernel=k),
          lambda k: {"x": rng.normal(0, 2e-4, (n, 6)) * np.where(
              rng.random((n, 1)) < 0.3, 100.0, 1.0)}, 10, after=lambda b: b.plans)
    agree(lambda k: TubeController("t", tube, instances=n, period=0.01, kernel=k),
          lambda k: {"x": rng.normal(0, 0.02, (n, 6)) * np.where(
              rng.random((n, 1)) < 0.3, 30.0, 1.0)}, 10,
          after=lambda b: np.hstack([b.z, b.v, b.plans]))


def fleet_selftest() -> None:
    """The fleet plant's RK4 step (the quadrotor FMU's C model) with faults and noise."""
    from hycosim.components.quadrotor.plant import QuadrotorFleet

    rng = np.random.default_rng(2)
    n = 3
    x0 = rng.normal(0, 0.3, (n, 12))
    agree(lambda k: QuadrotorFleet("p", n, x0=x0, substeps=2, array_ports=True, kernel=k),
          lambda k: {"f_t": rng.uniform(10, 30, (n, 1)), "torque": rng.normal(0, 0.2, (n, 3)),
                     "noise": rng.normal(0, 0.5, (n, 3)),
                     "disturbance": rng.normal(0, 0.5, (n, 3))}, 10, after=lambda b: b.x)
