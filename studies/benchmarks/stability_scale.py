"""Stability report at scale: wall time of ``hycosim stability --topology complete
--agents N`` (analysis and every report file) for N = 500, 1000, 3000, against the
dense baseline in the same process (eig of the 2N x 2N A_HS and its Lyapunov
solve, what the report did before) at the sizes where that baseline is affordable.
The aim is N = 3000 in under 30 s.

    python -m studies.benchmarks.stability_scale [--sizes 500,1000,3000] [--baseline 500]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np
from hycosim.components.formation.graph import complete
from hycosim.components.formation.stability import a_hs
from hycosim.studies.cli import main as cli


def report_seconds(n: int) -> float:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        rc = cli(["stability", "--topology", "complete", "--agents", str(n), "--out", out,
                  "--json"])
        dt = time.perf_counter() - t0
    if rc != 0:
        raise SystemExit(f"stability report failed for N = {n} (exit {rc})")
    return dt


def dense_seconds(n: int) -> float:
    import control

    t0 = time.perf_counter()
    A = a_hs(complete(n).G, 1.0, 2.0)
    np.linalg.eigvals(A)
    control.lyap(A.T, np.eye(2 * n))
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="500,1000,3000")
    ap.add_argument("--baseline", default="500", help="sizes for the dense baseline")
    a = ap.parse_args(argv)
    import contextlib
    import io

    rows = {}
    for n in (int(v) for v in a.sizes.split(",")):
        with contextlib.redirect_stdout(io.StringIO()):
            rows[n] = {"report_s": report_seconds(n)}
    for n in (int(v) for v in a.baseline.split(",") if v):
        rows.setdefault(n, {})["dense_baseline_s"] = dense_seconds(n)
        if "report_s" in rows[n]:
            rows[n]["speedup"] = rows[n]["dense_baseline_s"] / rows[n]["report_s"]
    print(json.dumps(rows, indent=2))
    return rows


if __name__ == "__main__":
    main()
