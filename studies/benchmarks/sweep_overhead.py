"""Sweep overhead: N runs of paper-noise as a shell loop would do them (one
``hycosim run`` process per run) against one ``hycosim sweep`` whose worker
processes import once and run many cases, both on one worker and on all cores.
Reports wall times and the ratio of the loop to each sweep, measured here and
now on this machine.

    python studies/benchmarks/sweep_overhead.py [--runs 8] [--duration 5]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hycosim.studies.sweep import run_sweep


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description="sweep overhead")
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--duration", type=float, default=5.0)
    args = ap.parse_args(argv)
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(root)}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        for seed in range(1, args.runs + 1):
            subprocess.run([sys.executable, "-m", "hycosim.studies.cli", "run", "paper-noise",
                            "--seed", str(seed), "--duration", str(args.duration),
                            "--no-figures", "--out", f"{tmp}/loop{seed}"],
                           check=True, capture_output=True, cwd=root, env=env)
        loop = time.perf_counter() - t0
        spec = {"base": "paper-noise", "seeds": list(range(1, args.runs + 1)),
                "set": {"duration": args.duration}}
        res = {}
        for workers in (1, os.cpu_count() or 1):
            t0 = time.perf_counter()
            run_sweep(spec, f"{tmp}/sweep{workers}", workers=workers, figures=False,
                      progress=False)
            res[workers] = time.perf_counter() - t0
    out = {"runs": args.runs, "flight_s": args.duration, "shell_loop_s": round(loop, 2),
           "per_run_loop_s": round(loop / args.runs, 3)}
    for w, t in res.items():
        out[f"sweep_{w}_workers_s"] = round(t, 2)
        out[f"loop_over_sweep_{w}_workers"] = round(loop / t, 2)
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
