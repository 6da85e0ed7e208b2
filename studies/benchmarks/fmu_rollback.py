"""Memory and cost of FMU rollback under the master's event location: the
quadrotor FMU hovering with a located watcher on its height (so every macro
step snapshots the FMU), for FMI 2.0 and 3.0.

Reports the resident-memory growth over a run (the second of two identical
runs, so the allocator's working size is not counted as growth) and the
cost of one snapshot: FMUBlock's serialised state (get + serialise + free, and
deserialise + set + free on restore) as a ratio to the FMU's raw get/set of an
in-memory state, measured in the same process.

    python studies/benchmarks/fmu_rollback.py [--steps 300000]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np
from hycosim.automaton import Diagram, Master
from hycosim.automaton.hybrid import Edge, HybridAutomaton, Mode
from hycosim.components.fmi.block import FMUBlock
from hycosim.fmus.build import build_fmu


def _rss_mib() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * 4096 / 2 ** 20


def _diagram(path) -> Diagram:
    plant = FMUBlock("q", path, inputs={"thrusts": ["T1", "T2", "T3", "T4"]},
                     outputs={"z": "z"}, parameters={"z0": 1.0})
    g = lambda t, x, u: u["z"][0] - 2.0  # noqa: E731 - never crossed: pure rollback cost
    watch = HybridAutomaton("watch", [Mode("LOW"), Mode("HIGH")],
                            [Edge("LOW", "HIGH", g, +1, hysteresis=1e-6)], "LOW",
                            semantics="located", inputs={"z": 1}, feedthrough=True)
    d = Diagram([plant, watch])
    d.set_input("q.thrusts", np.full(4, 2.0 * 9.81 / 4))
    d.connect("q.z", "watch.z")
    return d


def _snapshot_cost(path, n: int) -> dict:
    b = FMUBlock("q", path, inputs={"thrusts": ["T1", "T2", "T3", "T4"]})
    b.initialize(0.0)
    f = b._fmu
    get, setst, free = ((f.getFMUstate, f.setFMUstate, f.freeFMUstate) if b.fmi == 2 else
                        (f.getFMUState, f.setFMUState, f.freeFMUState))
    t0 = time.perf_counter()
    for _ in range(n):
        s = get()
        setst(s)
        free(s)
    raw = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(n):
        b.set_state(b.get_state())
    ours = time.perf_counter() - t0
    b.close()
    return {"raw_get_set_free_us": round(1e6 * raw / n, 2),
            "serialised_get_set_us": round(1e6 * ours / n, 2),
            "ratio_serialised_to_raw": round(ours / raw, 2)}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description="FMU rollback memory and cost")
    ap.add_argument("--steps", type=int, default=300_000)
    args = ap.parse_args(argv)
    res: dict = {"steps": args.steps}
    with tempfile.TemporaryDirectory() as tmp:
        for v in (2, 3):
            path = build_fmu(v, tmp)
            # The same run twice: the first brings the allocator to its working size (the
            # trace's arrays included); a leak per step shows as growth in the second.
            Master(_diagram(path), 0.01, event_location=True).run(args.steps * 0.01)
            before = _rss_mib()
            t0 = time.perf_counter()
            Master(_diagram(path), 0.01, event_location=True).run(args.steps * 0.01)
            wall = time.perf_counter() - t0
            res[f"fmi{v}"] = {"rss_growth_mib": round(_rss_mib() - before, 2),
                              "us_per_step": round(1e6 * wall / args.steps, 1),
                              **_snapshot_cost(path, 20_000)}
    print(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main()
