"""What ``BATCH = True`` buys a user's model in a sweep: the same sweep of
studies/examples/oscillator.py with its seeds one by one and as batches, in this process
(an in-process executor, no pool), interleaved rounds, medians and their ratio.

    python studies/benchmarks/model_batch.py [--seeds 20] [--batch 10] [--rounds 3]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import tempfile
import time
from pathlib import Path

from hycosim.studies import sweep

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "oscillator.py"


def _serial(batches):
    return contextlib.nullcontext(map(sweep.run_batch, batches))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--batch", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    spec = {"base": str(EXAMPLE), "seeds": list(range(1, args.seeds + 1)),
            "vary": {"k": [1.0, 4.0]}}
    times: dict[int, list[float]] = {1: [], args.batch: []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for b in times:
                t0 = time.perf_counter()
                sweep.run_sweep(spec, Path(tmp) / f"r{r}b{b}", executor=_serial, batch=b,
                                progress=False, figures=False)
                times[b].append(time.perf_counter() - t0)
    one, many = statistics.median(times[1]), statistics.median(times[args.batch])
    print(json.dumps({"runs": 2 * args.seeds, "batch": args.batch, "one_by_one_s": one,
                      "batched_s": many, "ratio": one / many, "rounds": times}, indent=2))


if __name__ == "__main__":
    main()
