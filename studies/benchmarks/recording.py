"""What a sparse or narrow recording costs the run: the default formation scenario (the
one ``hycosim run`` flies from a file that sets only ``duration``: 4 agents, the hybrid
controller) recorded every step, every 10th and every 100th step, in float64 and in
float32, in one process.

After one untimed run (a process's first costs about twice the next), each round runs every
recording once, in a rotated order (so a slow spell of this shared machine hits them
alike): the diagram built, a :class:`~automaton.master.Master` with ``record_every`` and
``record_dtype``, its run and the run's summary
(``studies.simulation._results``, what ``hycosim run`` computes), each timed in CPU
seconds (``time.process_time``). Reported per recording: the medians over the rounds of
the run's and of the run with its summary's CPU per agent-step, their ratios against
``record_every = 1`` in float64 of the same round (medians, and every round's), the
samples kept and the master's ``native_steps`` (every step after the first natively
when the compiled path ran them); the load average beside them. Recording fewer or
narrower samples should cost no more than recording every one (ratios at most about 1).

    python studies/benchmarks/recording.py [--duration 600] [--rounds 5]
        [--every 1,10,100] [--dtypes float64,float32]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def _scenario(duration: float):
    """The default scenario at ``duration`` s, as ``hycosim run`` loads a file of one key."""
    from hycosim.studies.scenario import load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "default.toml"
        path.write_text(f"duration = {float(duration)!r}\n")
        return load_scenario(path)


def _one(sc, every: int, dtype: str) -> dict:
    from hycosim.automaton import Master
    from hycosim.studies.builder import build
    from hycosim.studies.simulation import _results

    cpu = time.process_time
    d, info = build(sc, layout="fleet")
    m = Master(d, sc.dt, record=info.record, progress=False, record_every=every,
               record_dtype=dtype)
    c0 = cpu()
    tr = m.run(sc.duration)
    c1 = cpu()
    _results(sc, tr, info, "fleet", None, 0.0, None)
    c2 = cpu()
    steps = round(sc.duration / sc.dt)
    agent_steps = steps * sc.formation.agents
    return {"run_us": 1e6 * (c1 - c0) / agent_steps,
            "with_summary_us": 1e6 * (c2 - c0) / agent_steps,
            "samples": len(tr.t), "native_steps": m.native_steps, "steps": steps}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="flight (s)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--every", default="1,10,100", help="record_every values, comma-separated")
    ap.add_argument("--dtypes", default="float64,float32")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"`--rounds` must be an int >= 1; got {args.rounds}.")
    everies = sorted({int(e) for e in args.every.split(",")} | {1})
    dtypes = [x.strip() for x in args.dtypes.split(",")]
    if "float64" not in dtypes:
        dtypes.insert(0, "float64")
    configs = [(e, dt) for dt in dtypes for e in everies]
    base = (1, "float64")
    sc = _scenario(args.duration)
    load = os.getloadavg()[0]
    _one(sc, *base)  # untimed: the first run in a process costs about twice the next
    rows: dict[tuple[int, str], list[dict]] = {c: [] for c in configs}
    for r in range(args.rounds):
        for c in configs[r % len(configs):] + configs[:r % len(configs)]:
            rows[c].append(_one(sc, *c))
    out = []
    for c in configs:
        got, ref = rows[c], rows[base]
        ratio = [g["run_us"] / b["run_us"] for g, b in zip(got, ref, strict=True)]
        ratio_s = [g["with_summary_us"] / b["with_summary_us"]
                   for g, b in zip(got, ref, strict=True)]
        out.append({"record_every": c[0], "dtype": c[1], "samples": got[0]["samples"],
                    "native_steps": got[0]["native_steps"], "steps": got[0]["steps"],
                    "run_us_per_agent_step": round(float(np.median(
                        [g["run_us"] for g in got])), 3),
                    "with_summary_us_per_agent_step": round(float(np.median(
                        [g["with_summary_us"] for g in got])), 3),
                    "run_over_every1": round(float(np.median(ratio)), 3),
                    "with_summary_over_every1": round(float(np.median(ratio_s)), 3),
                    "run_ratios": [round(x, 3) for x in ratio]})
    report = {"scenario": "default (4 agents, hybrid)", "flight_s": args.duration,
              "rounds": args.rounds, "recordings": out,
              "load_average": [round(load, 2), round(os.getloadavg()[0], 2)],
              "cores": os.cpu_count()}
    print(json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    main()
