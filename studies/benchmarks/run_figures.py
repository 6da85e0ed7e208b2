"""The cost of ``hycosim run``'s figures: the default overview against every figure.

In one process, after one paper-noise run (30 s of flight), interleaved rounds of
``run_figures(..., "overview")`` (the default) and ``run_figures(..., "all")``
(the overview and the four detailed figures), medians and their ratio; then
end to end, interleaved fresh processes of ``hycosim run paper-noise`` (default
figures) and ``hycosim run paper-noise --no-figures``, medians and the
difference (what the figures add to the command, matplotlib's import included).
Prints JSON. A loaded machine inflates the absolute seconds, not the ratios as much.

    python studies/benchmarks/run_figures.py [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from hycosim.studies.figures import run_figures
    from hycosim.studies.scenario import load_scenario
    from hycosim.studies.simulation import simulate_scenario

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    trace, summary, info = simulate_scenario(load_scenario("paper-noise"), progress=False)
    times: dict[str, list[float]] = {"overview": [], "all": [], "command": [],
                                     "command_no_figures": []}
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with tempfile.TemporaryDirectory() as tmp:
        run_figures(Path(tmp) / "warm", trace, summary, info, "all")  # imports, font cache
        for r in range(args.rounds):
            for which in ("overview", "all"):
                t0 = time.perf_counter()
                run_figures(Path(tmp) / f"{which}{r}", trace, summary, info, which)
                times[which].append(time.perf_counter() - t0)
            for key, extra in (("command", []), ("command_no_figures", ["--no-figures"])):
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "hycosim.studies.cli", "run", "paper-noise",
                                "--out", str(Path(tmp) / f"{key}{r}"), *extra], cwd=tmp,
                               env=env, check=True, capture_output=True)
                times[key].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(json.dumps({
        "rounds": args.rounds, "load_average_start": load,
        "load_average_end": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "overview_s": round(med["overview"], 3), "all_figures_s": round(med["all"], 3),
        "overview_over_all": round(med["overview"] / med["all"], 3),
        "command_s": round(med["command"], 3),
        "command_no_figures_s": round(med["command_no_figures"], 3),
        "figures_add_s": round(med["command"] - med["command_no_figures"], 3),
    }, indent=2))


if __name__ == "__main__":
    main()
