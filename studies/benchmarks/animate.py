"""Animation cost: ``hycosim animate`` with its defaults (15 frames/s, speed 1, GIF) on
``paper-noise`` with the hybrid controller (4 agents, 30 s) and on the 64-agent grid of
``formation64.toml`` (4 s). Each render is reported in seconds and per frame, and as a
ratio against simulating the same run in the same process; its CPU time is given too,
as the wall time depends on the machine's load (also reported). The aim for the
4-agent, 30 s run is under 60 s on 2 cores.

    python studies/benchmarks/animate.py [--duration 30] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from hycosim.studies.animate import animate_run
from hycosim.studies.output import save_run
from hycosim.studies.scenario import load_scenario
from hycosim.studies.simulation import simulate_scenario

FORMATION64 = Path(__file__).with_name("formation64.toml")


def case(sc: dict, out: Path) -> dict:
    """Simulate ``sc`` into ``out``, render its animation; the timings."""
    tr, summary, info = simulate_scenario(sc, progress=False)
    save_run(out, tr, summary, info, figures=False)
    cpu = time.process_time()
    r = animate_run(out, out / "animation.gif", scenario=sc)
    cpu = time.process_time() - cpu
    return {"agents": summary["agents"], "flight_s": summary["duration_s"],
            "switches": len(summary["switches"]), "frames": r.frames,
            "render_s": round(r.seconds, 2), "render_cpu_s": round(cpu, 2),
            "ms_per_frame": round(1e3 * r.seconds / r.frames, 1),
            "simulate_s": round(summary["wall_time_s"], 2),
            "render_over_simulate": round(r.seconds / summary["wall_time_s"], 2),
            "gif_MiB": round((out / "animation.gif").stat().st_size / 2**20, 2),
            "gif": str(out / "animation.gif")}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description="animation cost")
    ap.add_argument("--duration", type=float, default=30.0, help="paper-noise flight (s)")
    ap.add_argument("--out", default=None, help="keep the runs and GIFs here")
    args = ap.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="hycosim-anim-"))
    res: dict = {"paper_noise": case(load_scenario("paper-noise", {"duration": args.duration}),
                               out / "paper-noise"),
           "formation64": case(load_scenario(FORMATION64), out / "formation64"),
           "aim_render_s_4_agents_30_s": 60.0,
           "load_average_1min": round(os.getloadavg()[0], 2), "cpus": os.cpu_count()}
    a, b = res["paper_noise"], res["formation64"]
    res["ms_per_frame_64_over_4"] = round(b["ms_per_frame"] / a["ms_per_frame"], 2)
    print(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main()
