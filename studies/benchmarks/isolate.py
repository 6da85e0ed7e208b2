"""What ``hycosim run --isolate`` costs: the same FMU-plant run in this process and in a
child process (:func:`studies.isolate.run_isolated`), interleaved rounds, medians.

The child's cost is a start (an interpreter, hycosim's imports, building the diagram
again) and one copy of the trace through the pipe; its steps run as they do here.
Reports the medians, the difference per run and that difference spread over the steps
(an upper bound on the cost per step: the fixed start-up is in it).

    python studies/benchmarks/isolate.py [--duration 5] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from hycosim.studies.isolate import run_isolated
from hycosim.studies.scenario import load_scenario
from hycosim.studies.simulation import StopOnSignals, isolated_child, simulate_interruptible


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    sc = load_scenario("paper-noise", {"duration": args.duration, "plant.kind": "fmu",
                                       "plant.fmu": ""})
    here, iso = [], []
    for _ in range(args.rounds):
        t0 = time.perf_counter()
        with StopOnSignals() as stop:
            trace, summary, _ = simulate_interruptible(sc, None, False, "fleet", stop)
        here.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        trace_i, summary_i, _ = run_isolated(isolated_child, sc, None, False, "fleet")
        iso.append(time.perf_counter() - t0)
        assert summary["status"] == summary_i["status"] == "ok"
    steps = summary["steps"]
    a, b = statistics.median(here), statistics.median(iso)
    print(json.dumps({"duration_s": args.duration, "steps": steps, "in_process_s": a,
                      "isolated_s": b, "ratio": b / a, "extra_per_run_s": b - a,
                      "extra_per_step_us": 1e6 * (b - a) / steps,
                      "rounds": {"in_process": here, "isolated": iso}}, indent=2))


if __name__ == "__main__":
    main()
