"""A sweep's aggregates (per case statistics), figures and ``REPORT.md``."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hycosim.automaton.atomic import write_text

from .spec import STATUSES, _fmt

if TYPE_CHECKING:
    from .execute import SweepResult


def _stats(values: list[float]) -> dict:
    import numpy as np
    from scipy import stats

    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    out: dict[str, Any] = {"n": int(x.size), "nonfinite": len(values) - int(x.size)}
    if x.size == 0:
        return out
    mean = float(np.mean(x))
    if x.size > 1:
        sd = float(np.std(x, ddof=1))
        half = float(stats.t.ppf(0.975, x.size - 1) * sd / math.sqrt(x.size))
    else:
        sd, half = float("nan"), float("nan")
    out.update(mean=mean, std=sd, ci95=[mean - half, mean + half], min=float(np.min(x)),
               max=float(np.max(x)))
    return out


def metric_columns(rows: list[dict], metrics: Iterable[str]) -> dict[str, list[str]]:
    """Each aggregated quantity -> the row columns it is made of.

    A metric that is a column stands for itself; a per-agent metric ``name`` for
    each column ``name[...]`` and for ``max(name)``, the worst agent.
    """
    cols: list[str] = []
    for r in rows:
        cols.extend(k for k in r if k not in cols)
    out: dict[str, list[str]] = {}
    for m in metrics:
        if m in cols:
            out[m] = [m]
            continue
        family = [c for c in cols if c.startswith(m + "[")]
        for c in family:
            out[c] = [c]
        if family:
            out[f"max({m})"] = family
    return out


def _value(row: dict, cols: list[str]):
    vals: list[float] = [v for v in (row.get(c) for c in cols)
                         if isinstance(v, (int, float)) and not isinstance(v, bool)]
    return max(vals) if len(vals) == len(cols) else None


def aggregate(cases: list[dict], rows: list[dict], metrics: list[str]) -> list[dict]:
    """Per case: status counts, violations, losses of control and metric statistics.

    The statistics (mean, sample std, 95 % confidence interval of the mean from
    the t distribution, min, max) are over the runs that produced a summary (ok
    and lost-control); failed runs only count.
    """
    qty = metric_columns(rows, metrics)
    out = []
    for case in cases:
        mine = [r for r in rows if r["case"] == case["index"]]
        done = [r for r in mine if r["status"] in ("ok", "lost-control", "lost-formation")]
        viol = [r.get("constraint_violations") or 0 for r in done]
        out.append({"case": case["index"], "label": case["label"], "values": case["values"],
                    "runs": len(mine),
                    "status": {s: sum(r["status"] == s for r in mine) for s in STATUSES},
                    "runs_with_violations": sum(v > 0 for v in viol),
                    "constraint_violations": int(sum(viol)),
                    "lost_control": sum(r["status"] == "lost-control" for r in mine),
                    "failed": sum(r["status"] == "failed" for r in mine),
                    "errors": sorted({r["error"] for r in mine if r["status"] == "failed"})[:5],
                    "metrics": {q: _stats([_value(r, c) for r in done])
                                for q, c in qty.items()}})
    return out


# ---------------------------------------------------------------------------- figures

def _figure_metrics(metrics: list[str], qty: dict[str, list[str]]) -> list[str]:
    """One quantity per requested metric: itself, or the worst agent of a family."""
    return [m if m in qty else f"max({m})" for m in metrics
            if m in qty or f"max({m})" in qty]


def _log_if_wide(ax, values: list[float]) -> bool:
    """A log axis when positive values span more than two decades (a lost run among
    good ones would otherwise flatten them)."""
    v = [x for x in values if math.isfinite(x)]
    if v and min(v) > 0 and max(v) / min(v) > 100:
        ax.set_yscale("log")
        return True
    return False


def _title(q: str) -> str:
    return f"{q[4:-1]} (worst agent)" if q.startswith("max(") else q


def _panels(plt, n: int, extra=(0.0, 0.0)):
    ncol = min(3, n)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol + extra[0], 3.4 * nrow + extra[1]),
                             squeeze=False)
    for ax in axes.flat[n:]:
        ax.axis("off")
    return fig, axes.flat[:n]


def _save(plt, fig, title: str, path: Path) -> Path:
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _distribution_panel(ax, q: str, cases: list[dict], data: list[list[float]], wide: bool):
    """A histogram for one case, else a box per case."""
    import numpy as np
    from matplotlib.ticker import MaxNLocator

    if len(cases) == 1:
        d = np.asarray(data[0], float)
        bins: Any = min(40, max(5, d.size // 10))
        if d.size and np.all(d == np.round(d)) and np.ptp(d) < 80:  # counts: one bar each
            bins = np.arange(d.min() - 0.5, d.max() + 1.5)
        ax.hist(d, bins=bins, color="tab:blue", alpha=0.8)
        if isinstance(bins, int):
            ax.xaxis.set_major_locator(MaxNLocator(5))
            ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        elif np.ptp(d) <= 10:
            ax.set_xticks(np.arange(d.min(), d.max() + 1))
        else:
            ax.xaxis.set_major_locator(MaxNLocator(6, integer=True))
        ax.set_ylabel("runs")
        ax.set_xlabel(_title(q))
    else:
        keep = [i for i, d in enumerate(data) if d]
        ax.boxplot([data[i] for i in keep], showmeans=True)
        _log_if_wide(ax, [v for d in data for v in d])
        ax.set_xticks(range(1, len(keep) + 1),
                      [cases[i]["label"].replace(", ", "\n") for i in keep],
                      rotation=45 if wide else 0, ha="right" if wide else "center", fontsize=7)
    ax.set_title(_title(q), fontsize=9)
    ax.grid(alpha=0.3)


def _against_panel(ax, q: str, p: str, agg: list[dict], varied: list[str], levels: list[str],
                   numeric: bool, legend: bool) -> None:
    """Mean of ``q`` against parameter ``p``, one series per value of the other keys."""
    import numpy as np

    log = _log_if_wide(ax, [a["metrics"][q]["mean"] for a in agg if a["metrics"][q].get("n")])
    groups: dict[str, list[dict]] = {}
    for a in agg:
        g = ", ".join(f"{k.split('.')[-1]}={_fmt(a['values'].get(k))}" for k in varied if k != p)
        groups.setdefault(g, []).append(a)
    for gi, (g, members) in enumerate(groups.items()):
        members = [m for m in members if m["metrics"][q].get("n")]
        if not members:
            continue
        xs = [m["values"][p] for m in members]
        x = np.array(xs, float) if numeric else \
            np.array([levels.index(json.dumps(v)) for v in xs], float)
        order = np.argsort(x)
        st = [members[i]["metrics"][q] for i in order]
        mean = np.array([s["mean"] for s in st])
        lo = np.array([s["ci95"][0] for s in st])
        hi = np.array([s["ci95"][1] for s in st])
        ok = np.isfinite(lo) & np.isfinite(hi) & ((lo > 0) | (not log))
        c = f"C{gi}"
        if numeric:
            ax.plot(x[order], mean, "o-", color=c, label=g or "mean", lw=1.2, ms=4)
            ax.fill_between(x[order][ok], lo[ok], hi[ok], color=c, alpha=0.2, lw=0)
        else:  # categories: no line between them, the groups side by side
            xg = x[order] + 0.08 * (gi - (len(groups) - 1) / 2)
            err = np.where(ok, [mean - lo, hi - mean], 0.0)
            ax.errorbar(xg, mean, yerr=err, fmt="o", color=c, label=g or "mean", ms=4,
                        capsize=3)
    if not numeric:
        ax.set_xticks(range(len(levels)), [_fmt(json.loads(v)) for v in levels])
        ax.set_xlim(-0.5, len(levels) - 0.5)
    ax.set_xlabel(p)
    ax.set_title(_title(q), fontsize=9)
    ax.grid(alpha=0.3)
    if legend and len(groups) > 1:
        ax.legend(fontsize=7)


def sweep_figures(out: Path, cases: list[dict], rows: list[dict], agg: list[dict],
                  metrics: list[str], varied: list[str]) -> list[Path]:
    """``distributions.png`` (per case) and ``vs_KEY.png`` (each metric against each
    swept key, mean and 95 % confidence band); returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    qty = metric_columns(rows, metrics)
    shown = _figure_metrics(metrics, qty)
    if not shown or not rows:
        return []
    out.mkdir(parents=True, exist_ok=True)
    # rotate the case labels when they would not fit side by side
    wide = len(cases) * max(len(x) for c in cases for x in c["label"].split(", ")) > 60
    fig, axes = _panels(plt, len(shown), (1.5, 1.0) if wide else (0.0, 0.0))
    for ax, q in zip(axes, shown, strict=True):
        data = [[v for r in rows if r["case"] == c["index"]
                 and r["status"] in ("ok", "lost-control", "lost-formation")
                 and (v := _value(r, qty[q])) is not None and math.isfinite(v)]
                for c in cases]
        _distribution_panel(ax, q, cases, data, wide)
    n = sum(a["runs"] for a in agg)
    files = [_save(plt, fig, f"Distributions per case ({n} runs; box: quartiles, triangle: "
                   f"mean)" if len(cases) > 1 else f"Distributions over {n} runs",
                   out / "distributions.png")]
    for p in varied:
        levels = list(dict.fromkeys(json.dumps(c["values"].get(p)) for c in cases))
        if len(levels) < 2:
            continue
        numeric = all(isinstance(json.loads(v), (int, float)) for v in levels)
        fig, axes = _panels(plt, len(shown))
        for i, (ax, q) in enumerate(zip(axes, shown, strict=True)):
            _against_panel(ax, q, p, agg, varied, levels, numeric, legend=i == 0)
        files.append(_save(plt, fig, f"Metrics against {p}: mean and 95 % confidence "
                           f"{'band' if numeric else 'interval'} over seeds",
                           out / f"vs_{re.sub(r'[^A-Za-z0-9_.-]+', '_', p)}.png"))
    return files


# ---------------------------------------------------------------------------- report

def _num(v) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.4g}"


_STATS_NOTE = ("Metrics: mean [95 % confidence interval of the mean, t distribution] (min - max) "
               "over the runs that finished with a summary (ok or lost control).")
_TABLES_NOTE = ("Per-agent columns, and every run, are in `runs.csv` / `runs.parquet`; all "
                "statistics in `sweep.json`.")


def write_report(out: Path, spec: dict, result: SweepResult, figures: list[Path]) -> None:
    from ..report_render import Bullets, Figure, Heading, Para, Table, markdown

    agg = result.aggregates
    state = "complete" if result.complete else "INCOMPLETE: run it again with --resume"
    head = (f"Base scenario `{spec['base']}`; {len(result.cases)} case(s), {result.total} runs; "
            f"{result.done} finished ({state}); executor {result.executor}; wall time of this "
            f"invocation {result.wall_time_s:.1f} s; CPU time of the finished runs "
            f"{result.cpu_time_s:.1f} s ({result.cpu_time_s / max(result.done, 1):.2f} s a run).")
    blocks: list = [Heading(f"Sweep `{spec['name']}`", 1), Para(head)]
    if spec["set"]:
        blocks.append(Para("Fixed for every run: " + ", ".join(f"`{k}` = {v!r}"
                                                             for k, v in spec["set"].items())
                           + "."))
    blocks.append(Table(["case", "runs", "ok", "lost control", "failed", "runs with violations",
                         "violations"],
                        [[f"{a['case']}: {a['label']}", a["runs"], a["status"]["ok"],
                          a["lost_control"], a["failed"], a["runs_with_violations"],
                          a["constraint_violations"]] for a in agg]))
    blocks.append(Para(_STATS_NOTE))
    qty = list(agg[0]["metrics"]) if agg else []
    shown = [q for q in qty if "[" not in q] or qty
    rows = []
    for a in agg:
        cells = []
        for q in shown:
            st = a["metrics"][q]
            cells.append("-" if not st.get("n") else
                         f"{_num(st['mean'])} [{_num(st['ci95'][0])}, {_num(st['ci95'][1])}] "
                         f"({_num(st['min'])} - {_num(st['max'])})")
        rows.append([f"{a['case']}: {a['label']}", *cells])
    blocks.append(Table(["case", *(f"`{q}`" for q in shown)], rows))
    missing = [m for m in spec["metrics"] if m not in qty and f"max({m})" not in qty]
    if missing and result.rows:
        blocks.append(Para(f"Metrics in the spec that no run reported: {', '.join(missing)}."))
    errors = [(a["label"], e) for a in agg for e in a["errors"]]
    if errors:
        blocks += [Para("Errors of failed runs (up to 5 distinct ones per case):"),
                   Bullets([f"{lbl}: `{' '.join(e.split())}`" for lbl, e in errors])]
    if figures:
        blocks += [Heading("Figures"), *(Figure(f"figures/{f.name}", f.stem) for f in figures)]
    blocks.append(Para(_TABLES_NOTE))
    write_text(out / "REPORT.md", markdown(blocks))
