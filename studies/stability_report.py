"""``hycosim stability``: a Lyapunov stability report for a topology and gains.

Writes ``report.md``, ``report.json``, ``poles.png`` and ``topology.png``
into ``--out``; ``--json`` prints the JSON to stdout as well.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from automaton.exceptions import ParameterError
from components.formation.graph import Topology, build_topology
from components.formation.stability import StabilityResult, analyze, common_lyapunov, sensing_subtopologies

__all__ = ["register", "write_report", "parse_leaders"]


def register(sub) -> None:
    p = sub.add_parser("stability", help="Lyapunov stability report of A_HS for a topology",
                       description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("--topology", default="paper",
                   help="paper (default), ring, line, star, complete, grid, random, or a "
                        ".csv/.json/.graphml file")
    p.add_argument("--agents", type=int, default=4, help="agents of a built-in topology")
    p.add_argument("--leaders", default="0", help="0-based leader indices, e.g. 0,2")
    p.add_argument("--pinning", type=float, default=1.0, help="leader pinning gain b_i")
    p.add_argument("--k1", type=float, default=1.0, help="position gain (default 1)")
    p.add_argument("--k2", type=float, default=2.0, help="velocity gain (default 2)")
    p.add_argument("--directed", action="store_true", help="treat the graph as directed")
    p.add_argument("--sensing", action="store_true",
                   help="also search a common Lyapunov function over every topology a "
                        "sensing range can make of this one (LMI)")
    p.add_argument("--out", default="stability-report", help="output folder")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier report in --out")
    p.add_argument("--json", action="store_true", help="print report.json to stdout")
    p.set_defaults(func=run)


def parse_leaders(text: str) -> list[int]:
    try:
        return [int(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise ParameterError(f"`--leaders` must be comma-separated 0-based indices; "
                             f"got {text!r}.") from None


def run(args: argparse.Namespace) -> int:
    topo = build_topology(args.topology, args.agents, parse_leaders(args.leaders), args.pinning,
                          args.directed)
    res = analyze(topo, args.k1, args.k2)
    extra = None
    if args.sensing:
        subs = sensing_subtopologies(topo)
        lmi = common_lyapunov([analyze(t, args.k1, args.k2).A for t in subs])
        extra = {"topologies": len(subs), "found": lmi["found"], "max_eig": lmi["max_eig"],
                 "status": lmi["status"], "statement": lmi["statement"]}
    from .output import OutputDir

    with OutputDir(args.out, ("report.json", "report.md", "poles.png", "topology.png"),
                   force=args.force, last="report.md") as out:
        data = write_report(res, out.staging, common=extra)
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        print(f"{res.verdict}\nreport: {Path(args.out) / 'report.md'}")
    return 0


def write_report(res: StabilityResult, out: Path, common: dict | None = None) -> dict:
    """Write report.md, report.json, poles.png, topology.png; return the JSON dict."""
    out.mkdir(parents=True, exist_ok=True)
    data = res.to_json()
    if common is not None:
        data["common_lyapunov"] = common
    (out / "report.json").write_text(json.dumps(data, indent=2))
    _poles_png(res, out / "poles.png")
    _topology_png(res.topology, out / "topology.png")
    (out / "report.md").write_text(_markdown(res, data))
    return data


def _markdown(res: StabilityResult, data: dict) -> str:
    t = res.topology
    lines = [f"# Stability report: topology `{t.name}`", "",
             f"**Verdict.** {res.verdict}", "",
             "| quantity | value |", "|---|---|",
             f"| agents | {t.n} |", f"| leaders (0-based) | {t.leaders} |",
             f"| pinning gains | {np.round(t.pinning, 4).tolist()} |",
             f"| directed | {t.directed} |", f"| k1, k2 | {res.k1:g}, {res.k2:g} |",
             f"| isolated agents | {t.isolated() or 'none'} |",
             f"| agents no leader reaches | {t.unreached() or 'none'} |",
             f"| Assumption 4 holds | {res.G_condition_holds} |",
             f"| A_HS Hurwitz | {res.hurwitz} |",
             f"| max Re eig(A_HS) | {res.max_real_part:.6g} |"]
    if data["lyapunov"]:
        ly = data["lyapunov"]
        lines += [f"| eig(P) range | {ly['P_min_eig']:.6g} .. {ly['P_max_eig']:.6g} |",
                  f"| residual of A'P + PA + I | {ly['residual']:.3g} |",
                  f"| decay-rate bound 1/(2 max eig P) | {ly['decay_rate_bound']:.4g} /s |"]
    if data["gain_condition"]:
        g = data["gain_condition"]
        lines.append(f"| k2^2/k1 vs bound | {g['k2_sq_over_k1']:.4g} vs {g['bound']:.4g} "
                     f"({'holds' if g['holds'] else 'fails'}) |")
    lines += ["", "## G = G^D - G^A + G^L", "", "```"]
    lines += ["  ".join(f"{v:7.3f}" for v in row) for row in t.G]
    lines += ["```", "", "## Eigenvalues", "", "| eig(G) | eig(A_HS) |", "|---|---|"]
    ea = [f"{z.real:.4f}{z.imag:+.4f}j" for z in res.eig_A]
    eg = [f"{z.real:.4f}{z.imag:+.4f}j" for z in res.eig_G]
    for i in range(len(ea)):
        lines.append(f"| {eg[i] if i < len(eg) else ''} | {ea[i]} |")
    if "common_lyapunov" in data:
        c = data["common_lyapunov"]
        lines += ["", "## Switching topologies (sensing range)", "",
                  f"Over the {c['topologies']} topologies a sensing range can make of this "
                  f"graph that keep Assumption 4: {c['statement']}"]
    lines += ["", "![poles](poles.png)", "", "![topology](topology.png)", ""]
    return "\n".join(lines)


def _poles_png(res: StabilityResult, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    z = res.eig_A
    ax.axvline(0.0, color="k", lw=0.8)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.scatter(z.real, z.imag, marker="x", s=60, color="C3", label="eig(A_HS)")
    if res.hurwitz:
        ax.axvline(res.max_real_part, color="C0", ls="--",
                   label=f"stability margin: max Re = {res.max_real_part:.4g}")
        ax.axvspan(res.max_real_part, 0.0, color="C0", alpha=0.08)
    ax.set_xlabel("Re(s) [1/s]")
    ax.set_ylabel("Im(s) [rad/s]")
    ax.set_title(f"A_HS poles, topology '{res.topology.name}', k1={res.k1:g}, k2={res.k2:g}")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _topology_png(t: Topology, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import networkx as nx

    g = t.to_networkx()
    fig, ax = plt.subplots(figsize=(5, 4.5))
    pos = nx.spring_layout(g, seed=1) if t.n > 3 else nx.circular_layout(g)
    colors = ["C3" if t.pinning[i] > 0 else "C0" for i in range(t.n)]
    nx.draw_networkx(g, pos, ax=ax, node_color=colors, font_color="white", arrows=t.directed,
                     labels={i: str(i) for i in range(t.n)})
    ax.set_title(f"topology '{t.name}': leaders (red) {t.leaders}")
    from matplotlib.lines import Line2D
    ax.legend(handles=[Line2D([], [], marker="o", ls="", color="C3", label="leader"),
                       Line2D([], [], marker="o", ls="", color="C0", label="follower")],
              loc="best", fontsize=8)
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
