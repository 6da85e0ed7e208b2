"""Master overhead per block per macro step.

A chain of 10 trivial blocks (a constant and nine pass-through gains with
feedthrough, so every step pays the output pass, the wiring and the step
pass) is simulated for ``--steps`` macro steps. The same work done as plain
Python calls in a loop (no master) is the baseline in the same process; the
report gives both, their ratio and the overhead in microseconds per block per
step. Recording is off: it is the master's cost, not the trace's.

    python studies/benchmarks/engine_overhead.py [--steps 20000]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from hycosim.automaton import Block, Diagram, Master


class _Pass(Block):
    def __init__(self, name: str):
        super().__init__(name, {"in": 1}, {"out": 1}, feedthrough=True)

    def output(self, t: float) -> None:
        self.y["out"] = self.u["in"]


class _Src(Block):
    def __init__(self, name: str):
        super().__init__(name, outputs={"out": 1})
        self.y["out"] = np.ones(1)


def build(n: int = 10) -> Diagram:
    d = Diagram([_Src("b0")] + [_Pass(f"b{i}") for i in range(1, n)])
    for i in range(1, n):
        d.connect(f"b{i - 1}.out", f"b{i}.in")
    return d


def baseline(d: Diagram, steps: int) -> float:
    """The blocks' own calls, no master: what any loop must pay."""
    blocks = list(d.blocks.values())
    t0 = time.perf_counter()
    for k in range(steps):
        t = k * 1e-3
        prev = None
        for b in blocks:
            if prev is not None:
                b.u["in"] = prev.y["out"]
            b.output(t)
            prev = b
        for b in blocks:
            b.do_step(t, 1e-3)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description="master overhead per block per step")
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--blocks", type=int, default=10)
    args = ap.parse_args(argv)
    d = build(args.blocks)
    m = Master(d, 1e-3, record=[], progress=False)
    best_master = best_base = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        m.run(args.steps * 1e-3)
        best_master = min(best_master, time.perf_counter() - t0)
        best_base = min(best_base, baseline(d, args.steps))
    per = 1e6 * best_master / (args.steps * args.blocks)
    per_base = 1e6 * best_base / (args.steps * args.blocks)
    res = {"blocks": args.blocks, "steps": args.steps,
           "master_us_per_block_step": round(per, 3),
           "bare_loop_us_per_block_step": round(per_base, 3),
           "overhead_us_per_block_step": round(per - per_base, 3),
           "ratio_master_to_bare_loop": round(per / per_base, 3), "aim_us": 5.0}
    print(json.dumps(res))
    return res


if __name__ == "__main__":
    main()
