"""CPU per agent-step of the batched Gauss-Newton NMPC (``controller.kind = "nmpc"``)
against the linear MPC, in the same process, on the study's regimes.

For each regime (its scenario, ``--duration`` seconds of flight) and fleet size (one seed:
the 4-agent formation; ``--seeds`` seeds as one fleet: 48 agents, as a sweep batches the
study's 12 held-out seeds), the MPC and the NMPC at the scenario's tuning run in turn,
``--rounds`` times interleaved (the fastest of each kept: a slow spell of this shared
machine hits both); the CPU time (``time.process_time``) of the whole run over its
agent-steps is the cost, as the study's compute table counts it. The NMPC's accepted
Gauss-Newton iterations per solve and its share of solves with a QP (a box active) are
printed beside it. ``--frontier`` also runs the NMPC at the stored MPC frontier points
of each regime (``studies/paper/tunings.toml``; ``--points``: that many, spread along
it, as the study picks them) as one fleet of tuning groups with the seeds, as the study
would, at the study's iteration cap (``plan.NMPC``) and at 20, and gives the CPU seconds
that regime's NMPC frontier costs per seed of a full flight (the regime's own
duration) and how far the two caps' metrics lie apart.

    python studies/benchmarks/nmpc_cost.py [--regimes a,b] [--duration 2] [--seeds 12]
        [--rounds 2] [--frontier [--points 4]]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def _run(sc, kind: str, seeds: list[int]) -> tuple[float, object]:
    from hycosim.studies.simulation import simulate_seeds

    t = time.process_time()
    _, info = simulate_seeds(sc, seeds, kind, traces=False)
    return time.process_time() - t, info


def _steps(sc, n_seeds: int) -> int:
    return max(round(sc.duration / sc.dt), 1) * sc.formation.agents * n_seeds


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--regimes", default="a,b,c,d,e,g")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--frontier", action="store_true")
    ap.add_argument("--points", type=int, default=0,
                    help="with --frontier: that many of the points, spread (0: all)")
    args = ap.parse_args(argv)

    from hycosim.studies.paper import plan
    from hycosim.studies.scenario import load_scenario
    from hycosim.studies.simulation import simulate_tunings

    out: dict = {"load_average": list(os.getloadavg()), "duration_s": args.duration,
                 "regimes": {}}
    warm = load_scenario("paper-noise", {"duration": 0.1})
    for kind in ("mpc", "nmpc"):  # builds, compiled kernels, imports: not measured
        _run(warm, kind, [1])
    for reg in args.regimes.split(","):
        scen = plan.REGIMES[reg][0]
        sc = load_scenario(scen, {"duration": args.duration})
        rec: dict = {"scenario": scen}
        for n in (1, args.seeds):
            seeds = list(range(1, n + 1))
            best: dict = {}
            for _ in range(args.rounds):
                for kind in ("mpc", "nmpc"):
                    cpu, info = _run(sc, kind, seeds)
                    if kind not in best or cpu < best[kind][0]:
                        best[kind] = (cpu, info)
            blk = best["nmpc"][1].controllers[0]
            solves = max(int(blk.counts.sum()), 1)
            us = {k: 1e6 * v[0] / _steps(sc, n) for k, v in best.items()}
            rec[f"agents_{4 * n}"] = {
                "mpc_us": round(us["mpc"], 2), "nmpc_us": round(us["nmpc"], 1),
                "ratio": round(us["nmpc"] / us["mpc"], 1),
                "nmpc_iterations_per_solve": round(float(blk.iterations.sum()) / solves, 3),
                "nmpc_qp_share": round(float(blk.counts[:, 1:].sum()) / solves, 4)}
            print(f"{reg} {scen} {4 * n:3d} agents: MPC {us['mpc']:7.2f} us, NMPC "
                  f"{us['nmpc']:7.1f} us per agent-step (x{us['nmpc'] / us['mpc']:.0f}); "
                  f"NMPC {rec[f'agents_{4 * n}']['nmpc_iterations_per_solve']:.2f} "
                  f"iterations per solve, QP share "
                  f"{rec[f'agents_{4 * n}']['nmpc_qp_share']:.3f}", flush=True)
        if args.frontier and plan.nmpc_points(reg):
            rec["frontier"] = {}
            for cap in dict.fromkeys((plan.NMPC["max_iter"], 20)):
                points = plan.nmpc_points(reg, cap)
                if args.points:
                    from hycosim.studies.paper.search import Tried, thin

                    points = [t.overrides for t in thin([Tried(o, None) for o in points],
                                                        args.points)]
                tunings = [load_scenario(scen, {"duration": args.duration, "controller.kind":
                                                "nmpc", **o}) for o in points]
                seeds = list(range(1, args.seeds + 1))
                t = time.process_time()
                got, _ = simulate_tunings(tunings, seeds, traces=False)
                cpu = time.process_time() - t
                full = load_scenario(scen)
                per_seed = cpu / (len(seeds) * args.duration) * full.duration
                rec["frontier"][f"cap_{cap}"] = {
                    "points": len(tunings),
                    "us_per_agent_step": round(1e6 * cpu / (_steps(sc, len(seeds))
                                                            * len(tunings)), 1),
                    "cpu_s_per_seed_full_flight": round(per_seed, 1),
                    "metrics": [[s["metrics"][k] for k in ("rms_attitude_error_rad",
                                                           "rms_torque_rate_Nm_per_s")]
                                for _, s in got]}
                print(f"{reg} {scen}: the NMPC (cap {cap}) at {len(tunings)} MPC frontier "
                      f"points costs {rec['frontier'][f'cap_{cap}']['us_per_agent_step']} us "
                      f"per agent-step, {per_seed:.1f} s of CPU per seed of its "
                      f"{full.duration:g} s flight", flush=True)
            caps = list(rec["frontier"].values())
            if len(caps) == 2:  # what the cap changes: the largest relative difference
                a, b = (np.array(c.pop("metrics"), dtype=float) for c in caps)
                rec["frontier"]["cap_metric_rel_diff"] = float(np.max(np.abs(a - b)
                                                                      / np.abs(b)))
                print(f"{reg}: the caps' per-agent RMS attitude errors and torque rates "
                      f"differ by {rec['frontier']['cap_metric_rel_diff']:.2g} at most "
                      f"(relative)", flush=True)
            else:
                caps[0].pop("metrics")
        out["regimes"][reg] = rec
    out["load_average_end"] = list(os.getloadavg())
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
