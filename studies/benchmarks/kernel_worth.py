"""What each accelerated kernel buys end to end: the closed loop with ONE kernel
switched off (``HYCOSIM_KERNEL_OFF=name``) against all kernels on.

For each size: the paper-noise closed loop (the 4-agent paper run, ``--single-s``
seconds of flight; and the ring fleets of ``scaling.py`` at N agents, ``--duration``
seconds), built with every kernel on and once with each registered kernel
(:data:`automaton.native.REGISTRY`) off alone. Everything runs in ONE process; each
round runs every (size, configuration) once in turn (interleaved, so a slow spell of
this shared machine hits them alike; ``--repeat`` runs of each, the fastest kept) and
the reported cost is the median over the rounds of ``stepping time (off) / stepping
time (all on)`` of the same round, minus 1
(``+0.25`` = 25 % slower without the kernel). ``--maneuver N`` adds the ring on
paper-maneuver's circle (its QP share, about 14 %), where the QP and the tube work.

    python studies/benchmarks/kernel_worth.py [--sizes 64,256,1024] [--rounds 5] [--repeat 2]
        [--duration 2] [--single-s 10] [--maneuver 256] [--kernels mixer,check]

The criterion (docs/decisions.md, D20): a kernel stays if switching it off alone
costs >= 5 % of the stepping at some N in 64..1024 or >= 10 % on the 4-agent run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _scenarios(sizes: list[int], duration: float, single_s: float, maneuver: int) -> dict:
    from hycosim.studies.scenario import load_scenario

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from end_to_end import ring_toml
    from scaling import scenario

    scs = {"paper-noise-4": load_scenario("paper-noise", {"duration": single_s})}
    for n in sizes:
        scs[f"ring-{n}"] = scenario(n, duration)
    if maneuver:
        with tempfile.TemporaryDirectory() as tmp:
            p = Path(tmp) / "maneuver.toml"
            p.write_text(ring_toml(maneuver, duration, maneuver=True))
            scs[f"maneuver-{maneuver}"] = load_scenario(str(p))
    return scs


def run_once(sc, off: str | None) -> float:
    """Build the scenario ``sc`` with kernel ``off`` switched off (None: all on); stepping
    seconds."""
    from hycosim.automaton import Master
    from hycosim.studies.builder import build

    if off is None:
        os.environ.pop("HYCOSIM_KERNEL_OFF", None)
    else:  # read when the blocks are built and when the run starts (the output check)
        os.environ["HYCOSIM_KERNEL_OFF"] = off
    try:
        d, info = build(sc, layout="fleet")
        master = Master(d, sc.dt, record=info.record, progress=False)
        t0 = time.perf_counter()
        master.run(sc.duration)
        return time.perf_counter() - t0
    finally:
        os.environ.pop("HYCOSIM_KERNEL_OFF", None)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="64,256,1024")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--single-s", type=float, default=10.0)
    ap.add_argument("--maneuver", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=2,
                    help="runs of each configuration per round; the fastest is kept")
    ap.add_argument("--kernels", default="", help="only these (default: every registered)")
    args = ap.parse_args(argv)
    if args.kernels:
        names = args.kernels.split(",")
    else:
        from hycosim.components import registered

        names = sorted(registered())
    scs = _scenarios([int(v) for v in args.sizes.split(",") if v], args.duration,
                     args.single_s, args.maneuver)
    for sc in scs.values():  # warm-up: imports, builds, design caches
        run_once(dataclasses.replace(sc, duration=0.05), None)
    load = os.getloadavg()[0]
    ratios: dict[str, dict[str, list[float]]] = {k: {n: [] for n in names} for k in scs}
    base_s: dict[str, list[float]] = {k: [] for k in scs}
    for _ in range(args.rounds):
        for key, sc in scs.items():
            on = min(run_once(sc, None) for _ in range(args.repeat))
            base_s[key].append(on)
            for name in names:
                off = min(run_once(sc, name) for _ in range(args.repeat))
                ratios[key][name].append(off / on)

    def med(v):
        return sorted(v)[len(v) // 2]

    table = {name: {key: round(med(ratios[key][name]) - 1.0, 3) for key in scs}
             for name in names}
    res = {"cost_of_switching_off": table,
           "all_on_stepping_s": {k: round(med(v), 4) for k, v in base_s.items()},
           "rounds": args.rounds, "load_average": [round(load, 2), round(os.getloadavg()[0], 2)],
           "criterion": ">= 0.05 at some ring N in 64..1024 (or the maneuver ring), "
                        "or >= 0.10 on paper-noise-4"}
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
