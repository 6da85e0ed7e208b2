"""Frontiers of tracking error against effort, dominance with paired seeds, time sharing.

Everything here works on the per-run table's rows (dicts) alone:

* :func:`points` - one point per tuning of an architecture in a scenario: mean error
  and effort over its seeds with 95 % confidence intervals, and the per-seed values.
* :func:`pareto` - the tunings no other tuning beats in both error and effort (means).
* :func:`dominance` - whether A's frontier dominates B's over the effort range where
  both exist: every B frontier point whose effort A can match has an A point of no more
  mean effort whose error is lower, the paired-seed 95 % interval of the difference
  below 0.
* :func:`time_share` - the (effort, error) curve of running controller a for a share s
  of the time and b for the rest, in RMS coordinates: sqrt((1 - s) a^2 + s b^2) per
  axis. It bends above the straight chord, so "below the chord" is no test of synergy.
"""

from __future__ import annotations

import math

import numpy as np

from .stats import Family, _ci

__all__ = ["beats_envelope", "dominance", "pareto", "points", "paired", "time_share"]


def points(rows: list[dict], scenario: str, arch: str, x: str = "dtau", y: str = "att",
           roles: tuple[str, ...] | None = None) -> list[dict]:
    """Per tuning of ``arch`` in ``scenario`` (of the runs of ``roles``, default all):
    ``tuning``, ``x``/``y`` (means) with ``x_ci``/``y_ci``, ``n`` and ``by_seed`` (seed ->
    row), ordered by effort. Tunings are told apart by their exact overrides."""
    groups: dict[str, dict[int, dict]] = {}
    for r in rows:
        if r["scenario"] == scenario and r["arch"] == arch and r["status"] != "failed" \
                and (roles is None or r.get("role", "scenario") in roles):
            groups.setdefault(r.get("overrides") or r["tuning"], {})[r["seed"]] = r
    out = []
    for by_seed in groups.values():
        tuning = next(iter(by_seed.values()))["tuning"]
        xs = [r[x] for r in by_seed.values()]
        ys = [r[y] for r in by_seed.values()]
        if not all(map(math.isfinite, xs + ys)):
            continue
        cx, cy = _ci(xs), _ci(ys)
        out.append({"arch": arch, "tuning": tuning, "x": cx["mean"], "y": cy["mean"],
                    "x_ci": (cx["low"], cx["high"]), "y_ci": (cy["low"], cy["high"]),
                    "n": len(by_seed), "by_seed": by_seed})
    return sorted(out, key=lambda p: (p["x"], p["y"]))


def pareto(pts: list[dict]) -> list[dict]:
    """The points not beaten in both coordinates (means) by another, by effort."""
    front = [p for p in pts if not any(q["x"] <= p["x"] and q["y"] <= p["y"] and
                                       (q["x"] < p["x"] or q["y"] < p["y"]) for q in pts)]
    return sorted(front, key=lambda p: p["x"])


def paired(a: dict, b: dict, key: str) -> dict:
    """Mean and 95 % CI of ``a - b`` in ``key`` over the seeds both points ran (paired
    by seed: the same noise realisation); n = 1 has no interval (NaN bounds)."""
    seeds = sorted(set(a["by_seed"]) & set(b["by_seed"]))
    d = [a["by_seed"][s][key] - b["by_seed"][s][key] for s in seeds]
    if not d:
        return {"mean": math.nan, "low": math.nan, "high": math.nan, "n": 0}
    return _ci(d)


def _better(a: dict, b: dict, y: str, margin: float = 0.0, family: Family | None = None
            ) -> tuple[bool, dict]:
    """Whether point a has a lower error than b, significantly: the paired interval of
    a - b lies below ``margin``, or with a ``family`` the one-sided paired test of a - b
    below ``margin`` decided with the family's (Holm's) correction; for n = 1 the
    difference itself."""
    d = paired(a, b, y)
    if d["n"] == 0:
        return False, d
    if family is not None:
        seeds = sorted(set(a["by_seed"]) & set(b["by_seed"]))
        diffs = [a["by_seed"][s][y] - b["by_seed"][s][y] - margin for s in seeds]
        scen = next(iter(a["by_seed"].values())).get("scenario", "")
        key = f"{scen}|{a['arch']}:{a['tuning']}|{b['arch']}:{b['tuning']}|{y}|{margin:g}"
        return family.better(key, diffs), d
    return (d["high"] < margin) if d["n"] > 1 else (d["mean"] < margin), d


def dominance(front_a: list[dict], front_b: list[dict], y: str = "att",
              margin: float = 0.0, family: Family | None = None) -> dict:
    """Does frontier A dominate frontier B over the effort range where both exist?

    Every B point whose effort A can match or undercut (``x_b >= min x_A``) is compared
    with the A points of no more mean effort; it is dominated when the best of them
    (lowest mean error) is lower with its paired interval below ``margin`` (0: simply
    lower). A dominates B when every compared B point is dominated (and there is one).

    Returns
    -------
    dict
        ``range`` (the compared effort range, or None), ``compared`` (per B point: its
        tuning, effort, the A tuning it met and the paired difference A - B), and
        ``dominates`` (bool).
    """
    compared = []
    for b in front_b:
        cands = [a for a in front_a if a["x"] <= b["x"] + 1e-12]
        if not cands:
            continue
        a = min(cands, key=lambda p: p["y"])
        ok, d = _better(a, b, y, margin, family)
        compared.append({"b": b["tuning"], "b_x": b["x"], "a": a["tuning"], "a_x": a["x"],
                         "diff": d, "dominated": ok})
    rng = (compared[0]["b_x"], compared[-1]["b_x"]) if compared else None
    return {"range": rng, "compared": compared,
            "dominates": bool(compared) and all(c["dominated"] for c in compared)}


def verdict(name_a: str, front_a: list[dict], name_b: str, front_b: list[dict],
            y: str = "att", margin: float = 0.0, family: Family | None = None) -> dict:
    """The pair's verdict in words, from :func:`dominance` both ways: "A dominates B",
    "B dominates A", or "neither dominates" with where each is significantly better (a
    crossing, reversals, or no difference: they are not the same finding)."""
    ab = dominance(front_a, front_b, y, margin, family)
    ba = dominance(front_b, front_a, y, margin, family)
    if ab["range"] is None and ba["range"] is None:
        text = "no common effort range"
    elif ab["dominates"] and not ba["dominates"]:
        text = f"{name_a} dominates {name_b}"
    elif ba["dominates"] and not ab["dominates"]:
        text = f"{name_b} dominates {name_a}"
    else:
        wa = sum(c["dominated"] for c in ab["compared"])
        wb = sum(c["dominated"] for c in ba["compared"])
        if wa and wb:
            how = (f"they cross: {name_a} is better at {wa} of {len(ab['compared'])} compared "
                   f"{name_b} points, {name_b} at {wb} of {len(ba['compared'])} compared "
                   f"{name_a} points")
        elif wa or wb:
            w, n, who, other = (wa, len(ab["compared"]), name_a, name_b) if wa else \
                (wb, len(ba["compared"]), name_b, name_a)
            how = (f"{who} is better at {w} of {n} compared {other} points, no significant "
                   f"difference at the rest")
        else:
            how = "no significant difference at any compared point"
        text = f"neither dominates ({how})"
    return {"a": name_a, "b": name_b, "a_over_b": ab, "b_over_a": ba, "text": text}


def beats_envelope(front: list[dict], fixed: list[dict], y: str = "att",
                   family: Family | None = None) -> list[dict]:
    """The points of ``front`` that beat every fixed point of no more mean effort with
    paired intervals (and have at least one to beat): where a switched controller is
    better than any fixed tuning at its effort."""
    out = []
    for p in front:
        rivals = [f for f in fixed if f["x"] <= p["x"] + 1e-12]
        if not rivals:
            continue
        diffs = [_better(p, f, y, family=family) for f in rivals]
        if all(ok for ok, _ in diffs):
            best = min(rivals, key=lambda f: f["y"])
            out.append({"tuning": p["tuning"], "x": p["x"], "y": p["y"],
                        "rival": best["arch"] + ": " + best["tuning"],
                        "diff": paired(best, p, y)})  # rival - switched, > 0: better
    return out


def time_share(a: tuple[float, float], b: tuple[float, float], shares) -> np.ndarray:
    """(effort, error) of running ``a`` for a share ``1 - s`` and ``b`` for ``s`` of the
    time, both RMS quantities: ``sqrt((1 - s) a_k^2 + s b_k^2)`` per coordinate k."""
    s = np.asarray(shares, dtype=float)[:, None]
    A, B = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return np.sqrt((1 - s) * A ** 2 + s * B ** 2)
