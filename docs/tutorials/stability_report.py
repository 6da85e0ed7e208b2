"""Tutorial: a stability report for your own formation topology.

Your formation is a graph: who sees whom, and which agents see the reference
(the leaders). hycosim checks the closed-loop formation error dynamics
A_HS = [[0, I], [-k1 G, -k2 G]] of eq. (55) for it (docs/model.md, D9): is
A_HS Hurwitz, the Lyapunov matrix P with its residual, and the topologies a
sensing range can produce.

Run it from the repository root::

    python docs/tutorials/stability_report.py [--out DIR]

The same report comes from the command line::

    hycosim stability --topology my_formation.csv --leaders 0 --k1 1 --k2 2 --sensing
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run from a clone

from hycosim.components.formation.graph import build_topology  # noqa: E402
from hycosim.components.formation.stability import analyze  # noqa: E402
from hycosim.studies.stability_report import sensing_analysis, write_report  # noqa: E402


def main(out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    # 1. Your topology: a five-agent "arrow"; agent 0 leads, a_ij = 1 when i sees j.
    #    A .csv adjacency (no header) is what `hycosim stability --topology FILE` reads.
    adjacency = np.array([[0, 1, 1, 0, 0],
                          [1, 0, 1, 1, 0],
                          [1, 1, 0, 0, 1],
                          [0, 1, 0, 0, 1],
                          [0, 0, 1, 1, 0]])
    csv = out / "arrow.csv"
    np.savetxt(csv, adjacency, fmt="%d", delimiter=",")
    topo = build_topology(str(csv), leaders=[0], pinning=1.0)

    # 2. The analysis for the consensus gains k1, k2 of eq. (52).
    res = analyze(topo, k1=1.0, k2=2.0)
    print(res.verdict)
    print(f"eig(G) = {np.round(res.eig_G.real, 4).tolist()}; "
          f"max Re eig(A_HS) = {res.max_real_part:.4f}")

    # 3. With a sensing range, edges drop out as agents move apart: is there one
    #    Lyapunov function for every topology that can arise? (an LMI, needs cvxpy)
    common = sensing_analysis(topo, res)
    print(f"{common['topologies']} sensing topologies; common Lyapunov function: "
          f"{common['statement']}")

    # 4. The report a colleague can read: report.md, report.html, report.json and figures.
    data = write_report(res, out / "report", common=common)
    print(f"report: {out / 'report' / 'report.md'}")
    return data


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="output folder (default: a temporary one)")
    a = ap.parse_args()
    main(Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="hycosim-stability-")))
