"""Where one of the study's sweep batches spends its CPU: a regime's frontier tunings of one
architecture on the study's seeds, batched as the study batches them (one fleet of tuning
groups, at most 512 agents), run once to warm the process (builds, BLAS) and then under
cProfile; prints the CPU per agent-step and the largest costs.

    python studies/benchmarks/study_batch.py --regime a --arch pd --tunings 10

A profile, not a ratio: it says which part of a batch (the native step, the blocks still in
numpy, the metrics, the build) to make cheaper next.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time


def main(argv: list[str] | None = None) -> int:
    from hycosim.studies.paper import plan
    from hycosim.studies.paper.runs import FLEET_AGENTS
    from hycosim.studies.scenario import load_scenario
    from hycosim.studies.sweep.execute import batches, run_batch

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--regime", default="a", choices=sorted(plan.REGIMES))
    p.add_argument("--arch", default="pd", choices=plan.searched())
    p.add_argument("--tunings", type=int, default=10, help="frontier tunings in the batch")
    p.add_argument("--top", type=int, default=25, help="rows of the profile shown")
    args = p.parse_args(argv)
    scen = plan.REGIMES[args.regime][0]
    kind = plan.arch(args.arch).kind
    cases = plan.cases(args.regime, args.arch, False)[:args.tunings]
    tasks = [{"key": f"{i}:{s}", "case": i, "seed": s, "base": scen,
              "overrides": {"controller.kind": kind, **over, "seed": s}, "values": {}}
             for i, (_, over) in enumerate(cases) for s in plan.SEEDS]
    groups = batches(tasks, len(plan.SEEDS), fleet=FLEET_AGENTS)
    run_batch(groups[0][:1])  # warm: the first build, BLAS, the compiled kernels
    sc = load_scenario(scen, {})
    steps = round(sc.duration / sc.dt) * sc.formation.agents * len(tasks)
    prof = cProfile.Profile()
    t = time.process_time()
    prof.enable()
    rows = [r for g in groups for r in run_batch(g)]
    prof.disable()
    cpu = time.process_time() - t
    print(f"regime {args.regime} ({scen}), {args.arch}: {len(cases)} tunings x "
          f"{len(plan.SEEDS)} seeds in {len(groups)} batch(es), {len(rows)} runs, "
          f"{steps:.3g} agent-steps: {cpu:.2f} s CPU, {1e6 * cpu / steps:.3g} us per "
          f"agent-step")
    pstats.Stats(prof).sort_stats("cumulative").print_stats(args.top)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
