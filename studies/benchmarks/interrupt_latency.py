"""How long ``hycosim run`` takes to exit after SIGINT or SIGTERM.

Starts ``hycosim run paper-noise --duration 120 --progress`` in a child process,
reads its progress bar until it shows ``--after`` seconds of stepping, sends the
signal and times the exit; the partial results are then loaded. Reports, per
trial, the latency, the exit code, the time reached and the stepping time before
the signal (the latency is to be read against it: what the stop has to save).

    python studies/benchmarks/interrupt_latency.py [--after 2] [--trials 3] [--signal INT]
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def trial(out: Path, after: float, sig: signal.Signals) -> dict:
    p = subprocess.Popen([sys.executable, "-m", "hycosim.studies.cli", "run", "paper-noise",
                          "--duration", "120", "--out", str(out), "--no-figures", "--progress"],
                         cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    buf, stepped = b"", 0.0
    while stepped < after:
        c = p.stderr.read(1)
        if not c:
            raise RuntimeError(f"the run ended early: {buf.decode()!r}")
        buf += c
        m = re.search(rb"%\s+([0-9.]+) s$", buf) if c == b"s" else None
        stepped = float(m.group(1)) if m else stepped
    t0 = time.perf_counter()
    p.send_signal(sig)
    p.communicate()
    latency = time.perf_counter() - t0
    from hycosim.automaton import Trace

    s = json.loads((out / "summary.json").read_text())
    tr = Trace.load_npz(out / "trace.npz")
    return {"latency_s": round(latency, 3), "exit": p.returncode, "status": s["status"],
            "t_reached": s["t_reached"], "trace_end": float(tr.t[-1]),
            "stepping_before_signal_s": stepped}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description="exit latency of hycosim run on a signal")
    ap.add_argument("--after", type=float, default=2.0, help="seconds of stepping first")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--signal", choices=("INT", "TERM"), default="INT")
    args = ap.parse_args(argv)
    sig = signal.Signals[f"SIG{args.signal}"]
    with tempfile.TemporaryDirectory() as tmp:
        runs = [trial(Path(tmp) / f"run{i}", args.after, sig) for i in range(args.trials)]
    res = {"signal": sig.name, "trials": runs,
           "max_latency_s": max(r["latency_s"] for r in runs)}
    print(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main()
