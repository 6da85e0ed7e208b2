"""What the master's output check (shape and finiteness of every output after
every output pass) costs.

Two diagrams, each run with ``check_outputs=True`` (the default) and with
``check_outputs=False`` (the baseline) in the same process, alternating, best
of ``--repeat``: the engine chain of ``engine_overhead.py`` (10 trivial blocks:
the worst case, nothing but overhead) and the paper's 4-agent formation
(``paper-noise``, hybrid controller: what a study pays). The report gives the
wall times and their ratio.

    python studies/benchmarks/output_check.py [--steps 20000] [--duration 10] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import time

from hycosim.automaton import Master


def _best(make, t_stop: float, repeat: int) -> dict:
    """Best wall time with and without the check; the two alternate, so a change in the
    machine's load hits both alike."""
    best = {False: float("inf"), True: float("inf")}
    for _ in range(repeat):
        for check in (False, True):
            diagram, step, record = make()
            m = Master(diagram, step, record=record, progress=False, check_outputs=check)
            t0 = time.perf_counter()
            m.run(t_stop)
            best[check] = min(best[check], time.perf_counter() - t0)
    return {"unchecked_s": round(best[False], 4), "checked_s": round(best[True], 4),
            "ratio": round(best[True] / best[False], 4)}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description="cost of the master's output check")
    ap.add_argument("--steps", type=int, default=20000, help="steps of the engine chain")
    ap.add_argument("--duration", type=float, default=10.0, help="formation run (s)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    from hycosim.studies.benchmarks.engine_overhead import build as chain
    from hycosim.studies.builder import build as formation
    from hycosim.studies.scenario import load_scenario

    sc = load_scenario("paper-noise", {"duration": args.duration})
    res = {"engine_chain_10_blocks": {"steps": args.steps,
                                      **_best(lambda: (chain(10), 1e-3, []),
                                              args.steps * 1e-3, args.repeat)},
           "formation_4_agents": {"steps": round(args.duration / sc.dt),
                                  **_best(lambda: (formation(sc)[0], sc.dt, None),
                                          args.duration, args.repeat)}}
    print(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main()
