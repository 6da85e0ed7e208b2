"""Your own plant with an MPC, a tube-MPC and a switch between them.

A mass-spring-damper (m x'' = -k x - c x' + u + w) is regulated to rest from
x = 1 m; a 1 N push arrives at t = 4 s. A switching controller runs the
primary MPC while the position error is small and the tube-MPC (robust to the
push) while it is larger than eps, with hysteresis and a dwell time. Both
respect |u| <= 2 N and |du| <= 0.8 N per sample, across switches too, and
both are offset-free: a disturbance estimator feeds the push's estimate to
their prediction models (``E = B``). Pass ``--no-estimator`` to see the
offset the push leaves without it.
Run: ``python docs/tutorials/mpc_switch.py``.
"""
import sys

import numpy as np
from hycosim.automaton import Diagram, Edge, Master, ODEBlock, Step
from hycosim.components.control.blocks import (
    DisturbanceEstimator,
    MPCController,
    SwitchingController,
    TubeController,
)
from hycosim.components.control.mpc import LinearMPC
from hycosim.components.control.tube import TubeMPC
from scipy.linalg import expm

m, k, c, dt = 1.0, 2.0, 0.5, 0.05
Ac = np.array([[0.0, 1.0], [-k / m, -c / m]])
Bc = np.array([[0.0], [1.0 / m]])
E = expm(np.block([[Ac, Bc], [np.zeros((1, 3))]]) * dt)     # exact zero-order hold
A, B = E[:2, :2], E[:2, 2:]
offset_free = "--no-estimator" not in sys.argv
design = dict(Np=30, Nc=10, Q=np.diag([10.0, 1.0]), R=[[0.1]], u_min=[-2.0], u_max=[2.0],
              du_min=[-0.8], du_max=[0.8], E=B if offset_free else None)
mpc = LinearMPC(A, B, **design)
tube = TubeMPC(A, B, **design, w_bar=np.abs(B[:, 0]) * 1.0 + 1e-6)


def S(t, x, u):                               # guard: |position error| - eps, per instance
    return np.abs(u["x"][:, 0]) - 0.05


switch = SwitchingController("ctrl", {"MPC": MPCController("mpc", mpc, period=dt),
                                      "TUBE": TubeController("tube", tube, period=dt)},
                             [Edge("MPC", "TUBE", S, +1, hysteresis=0.01, dwell=0.5),
                              Edge("TUBE", "MPC", S, -1, hysteresis=0.01, dwell=0.5)], "MPC")
plant = ODEBlock("plant", lambda t, x, u: Ac @ x + Bc[:, 0] * (u["u"][0] + u["w"][0]),
                 [1.0, 0.0], {"u": 1, "w": 1})
d = Diagram([plant, switch, Step("push", 4.0, after=[1.0])])
d.connect("plant.y", "ctrl.x")
d.connect("ctrl.u", "plant.u")
d.connect("push.out", "plant.w")
if offset_free:
    d.add(DisturbanceEstimator("est", A, B, gain=0.3, period=dt))
    for src, dst in (("plant.y", "est.x"), ("ctrl.u", "est.u"), ("est.d", "ctrl.d")):
        d.connect(src, dst)


def main():
    trace = Master(d, dt).run(10.0)
    u = trace["ctrl.u"][:, 0]
    print(f"switches: {[(round(j.t, 2), j.target) for j in trace.jumps]}")
    print(f"max |u| = {np.abs(u).max():.3f} N, max |du| = {np.abs(np.diff(u)).max():.3f} N")
    print(f"x(10 s) = {trace['plant.y'][-1, 0]:.4f} m")
    return trace


if __name__ == "__main__":
    main()
