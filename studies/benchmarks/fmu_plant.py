"""Cost per agent-step of the plant: our quadrotor FMU (FMI 2.0 and 3.0, one
instance per agent, through FMUBlock) against the Python plant (single and
vectorised fleet), fed the same inputs, in one process, as ratios.

    python studies/benchmarks/fmu_plant.py [--agents 4] [--steps 2000]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np
from hycosim.components.fmi.block import FMUBlock
from hycosim.components.quadrotor.plant import QuadrotorFleet, QuadrotorParams, QuadrotorPlant
from hycosim.fmus.build import build_fmu

P = QuadrotorParams()


def _loop(blocks, steps, set_inputs) -> float:
    t0 = time.perf_counter()
    for k in range(steps):
        t = k * 0.01
        for b in blocks:
            b.output(t)
            set_inputs(b)
            b.do_step(t, 0.01)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description="FMU plant cost")
    ap.add_argument("--agents", type=int, default=4)
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args(argv)
    n, k = args.agents, args.steps
    T = np.full(4, P.m * P.g / 4)
    zero = np.zeros(3)
    res: dict = {"agents": n, "steps": k}
    py = [QuadrotorPlant(f"p{i}", P) for i in range(n)]
    for b in py:
        b.initialize(0.0)
    wall_py = _loop(py, k, lambda b: b.u.update(f_t=np.array([P.m * P.g]), torque=zero,
                                                noise=zero, disturbance=zero))
    fleet = QuadrotorFleet("f", n, P)
    fleet.initialize(0.0)
    for i in range(n):
        fleet.u.update({f"f_t{i}": np.array([P.m * P.g]), f"torque{i}": zero,
                        f"noise{i}": zero, f"disturbance{i}": zero})
    wall_fleet = _loop([fleet], k, lambda b: None)
    res["python_single_us_per_agent_step"] = round(1e6 * wall_py / (n * k), 2)
    res["python_fleet_us_per_agent_step"] = round(1e6 * wall_fleet / (n * k), 2)
    with tempfile.TemporaryDirectory() as tmp:
        for v in (2, 3):
            path = build_fmu(v, tmp)
            units = [FMUBlock(f"q{i}", path, inputs={"thrusts": ["T1", "T2", "T3", "T4"]},
                              outputs={"state": ["x", "y", "z", "vx", "vy", "vz", "phi",
                                                 "theta", "psi", "dphi", "dtheta", "dpsi"]})
                     for i in range(n)]
            for u in units:
                u.initialize(0.0)
            wall = _loop(units, k, lambda b: b.u.__setitem__("thrusts", T))
            for u in units:
                u.close()
            per = 1e6 * wall / (n * k)
            res[f"fmi{v}_us_per_agent_step"] = round(per, 2)
            res[f"fmi{v}_ratio_to_python_single"] = round(wall / wall_py, 3)
            res[f"fmi{v}_ratio_to_python_fleet"] = round(wall / wall_fleet, 3)
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
