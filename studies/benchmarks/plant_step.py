"""Cost per agent-step of the quadrotor plant: N single plants against one
vectorised fleet, N = 1, 4, 64, in one process.

    python studies/benchmarks/plant_step.py [--steps 2000] [--substeps 1]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from hycosim.components.quadrotor.plant import QuadrotorFleet, QuadrotorParams, QuadrotorPlant


def _time(fn, steps: int, repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for k in range(steps):
            fn(k * 0.01)
        best = min(best, time.perf_counter() - t0)
    return best


def bench(n: int, steps: int, substeps: int) -> dict:
    P = QuadrotorParams()
    rng = np.random.default_rng(0)
    singles = [QuadrotorPlant(f"p{i}", P, substeps=substeps) for i in range(n)]
    fleet = QuadrotorFleet("fleet", n, P, substeps=substeps)
    for i, p in enumerate(singles):
        tau, noise = rng.uniform(-1e-3, 1e-3, 3), rng.uniform(-1e-3, 1e-3, 3)
        p.u.update(f_t=np.array([P.m * P.g]), torque=tau, noise=noise, disturbance=np.zeros(3))
        fleet.u.update({f"f_t{i}": p.u["f_t"], f"torque{i}": tau, f"noise{i}": noise,
                        f"disturbance{i}": np.zeros(3)})

    def step_singles(t):
        for p in singles:
            p.do_step(t, 0.01)

    def step_fleet(t):
        fleet.do_step(t, 0.01)

    ts, tf = _time(step_singles, steps), _time(step_fleet, steps)
    return {"agents": n, "single_us_per_agent_step": round(1e6 * ts / (steps * n), 2),
            "fleet_us_per_agent_step": round(1e6 * tf / (steps * n), 2),
            "speedup_fleet_over_single": round(ts / tf, 2)}


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description="plant cost per agent-step")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--substeps", type=int, default=1)
    args = ap.parse_args(argv)
    rows = [bench(n, args.steps, args.substeps) for n in (1, 4, 64)]
    for r in rows:
        print(json.dumps(r))
    return rows


if __name__ == "__main__":
    main()
