"""The study's frontier statistics and claims: unit tests on synthetic runs, and the study
itself (--quick, short) whose every claim recomputes from its per-run table alone."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hycosim.studies.paper import plan
from hycosim.studies.paper.claims import CLAIMS, _c5, _front, judge, switching_table
from hycosim.studies.paper.frontier import (
    beats_envelope,
    dominance,
    pareto,
    points,
    time_share,
    verdict,
)
from hycosim.studies.paper.runs import SUMMARY_NAMES, convergence_factor, read_table

from tests.e2e.quick_study import SETS


def _rows(scenario, arch, tuning, x, y, seeds=(1, 2, 3, 4), noise=0.01, **extra):
    """Synthetic runs of one tuning: effort x, error y, with a per-seed factor shared by
    every controller of that seed (paired noise)."""
    out = []
    for s in seeds:
        f = 1.0 + noise * (s - 2.5)
        reg = plan.regime_of(scenario)
        role = "frontier" if reg and plan.stored_search(reg, arch) else "grid"
        out.append({"run": "", "regime": "a", "scenario": scenario, "arch": arch,
                    "tuning": tuning, "seed": s, "status": "ok", "dtau": x * f, "tau": x,
                    "att": y * f, "pos": y, "role": role, **extra})
    return out


def test_pareto_keeps_the_points_nothing_beats_in_both_coordinates():
    rows = (_rows("s", "a", "1", 1.0, 3.0) + _rows("s", "a", "2", 2.0, 1.0)
            + _rows("s", "a", "3", 3.0, 2.0) + _rows("s", "a", "4", 0.5, 5.0))
    front = pareto(points(rows, "s", "a"))
    assert [p["tuning"] for p in front] == ["4", "1", "2"]  # "3" costs more and is worse
    p = points(rows, "s", "a")[0]
    assert p["n"] == 4 and p["y_ci"][0] < p["y"] < p["y_ci"][1]


def test_dominance_over_the_common_effort_range_with_paired_intervals():
    a = pareto(points(_rows("s", "A", "a1", 1.0, 1.0) + _rows("s", "A", "a2", 2.0, 0.5),
                      "s", "A"))
    b_rows = _rows("s", "B", "b1", 1.5, 1.2) + _rows("s", "B", "b2", 3.0, 0.8)
    b = pareto(points(b_rows, "s", "B"))
    d = dominance(a, b)
    assert d["range"] == pytest.approx((1.5, 3.0)) and d["dominates"]
    assert [(c["b"], c["a"]) for c in d["compared"]] == [("b1", "a1"), ("b2", "a2")]
    c = d["compared"][0]
    assert c["a"] == "a1" and c["diff"]["mean"] == pytest.approx(-0.2) and c["diff"]["high"] < 0
    assert verdict("A", a, "B", b)["text"] == "A dominates B"
    # a retuned B point below A's frontier at no more effort: no longer dominated
    b2 = pareto(points(b_rows + _rows("s", "B", "b3", 1.8, 0.4), "s", "B"))
    assert not dominance(a, b2)["dominates"]
    assert verdict("A", a, "B", b2)["text"] == "B dominates A"
    # within the noise (unpaired noise: the seeds disagree in sign) nobody dominates
    noisy = [{**r, "att": r["att"] * (1 + 0.5 * (-1) ** r["seed"])}
             for r in _rows("s", "C", "c1", 1.5, 1.0)]
    assert not dominance(a, pareto(points(noisy, "s", "C")))["dominates"]
    assert dominance(a, [])["range"] is None
    # B below A's cheapest point is not compared: A cannot spend that little
    assert dominance(a, pareto(points(_rows("s", "D", "d", 0.5, 0.1), "s", "D")))["range"] \
        is None


def test_a_switched_point_beats_the_fixed_envelope_only_against_all_cheaper_points():
    fixed = pareto(points(_rows("s", "F", "f1", 1.0, 2.0) + _rows("s", "F", "f2", 3.0, 1.0),
                          "s", "F"))
    good = pareto(points(_rows("s", "S", "s1", 2.0, 1.5), "s", "S"))
    bad = pareto(points(_rows("s", "S", "s2", 3.5, 1.2), "s", "S"))
    low = pareto(points(_rows("s", "S", "s3", 0.5, 9.0), "s", "S"))
    assert [b["tuning"] for b in beats_envelope(good, fixed)] == ["s1"]
    assert beats_envelope(bad, fixed) == [] and beats_envelope(low, fixed) == []


def test_time_sharing_curve_bends_above_the_chord_in_rms_coordinates():
    a, b = (1.0, 4.0), (3.0, 1.0)
    c = time_share(a, b, np.linspace(0, 1, 11))
    assert c[0] == pytest.approx(a) and c[-1] == pytest.approx(b)
    assert c[5] == pytest.approx([math.sqrt(5.0), math.sqrt(8.5)])
    # on the chord at the curve's effort the error is lower: the curve lies above it
    x = c[1:-1, 0]
    chord = a[1] + (b[1] - a[1]) * (x - a[0]) / (b[0] - a[0])
    assert np.all(c[1:-1, 1] > chord)


def test_convergence_factor_of_linear_and_quadratic_sequences():
    assert convergence_factor(10.0 * 0.78 ** np.arange(30) + 5.0) == pytest.approx(0.78)
    e = [0.5]
    for _ in range(5):
        e.append(e[-1] ** 2)
    assert convergence_factor(np.array(e) + 1.0) < 0.1
    assert convergence_factor([3.0, 1.0, 1.0, 1.0]) == 0.0  # one step, then nothing


def _regime_rows(hybrid_y, mpc=(("q_angle=1000", 2.3, 5e-4),)):
    scen = plan.REGIMES["a"][0]
    rows = _rows(scen, "hybrid", "eps=0.0007", 2.2, hybrid_y)
    for tuning, x, y in mpc:
        rows += _rows(scen, "mpc", tuning, x, y)
    return rows


_C5 = next(c for c in CLAIMS if c.id == "C5")


def test_c5_follows_the_frontiers_whichever_way_they_come_out():
    # the hybrid beats the one MPC tuning at no more effort: it dominates
    _, holds, text = _c5(_regime_rows(4e-4), _C5)
    assert holds and "(a) paper-noise: the hybrid dominates MPC" in text
    # a retuned MPC (q_angle 2000: less error at less effort) dominates the hybrid (as the
    # MPC's frontier: a searched frontier is its stored points, not filtered again)
    _, holds, text = _c5(_regime_rows(4e-4, [("q_angle=2000", 2.1, 3.6e-4)]), _C5)
    assert not holds and "(a) paper-noise: MPC dominates the hybrid" in text


def test_switching_table_has_the_random_null_per_regime():
    scen = plan.REGIMES["a"][0]
    rows = (_regime_rows(4e-4) + _rows(scen, "sw_random", "switch_level=0.5", 2.1, 4.5e-4)
            + _rows(scen, "tube", "lqr_q_angle=2000", 4.0, 3e-4))
    tab = [t for t in switching_table(rows) if t["regime"] == "a"]
    laws = [t["law"] for t in tab]
    assert laws == ["hybrid (error guard)", "switch on constraint activity",
                    "switch on the disturbance estimate", "random time share (null)"]
    hyb = tab[0]  # (2.2, 4e-4) against the null's (2.1, 4.5e-4): they cross
    assert hyb["dominates_null"] is False and hyb["null_dominates"] is False
    assert hyb["points"] == 1 and tab[3]["dominates_null"] is None


# ------------------------------------------------------------------------ the study


def test_every_claim_recomputes_from_the_per_run_table_alone(study):
    out, claims = study
    on_disk = json.loads((out / "claims.json").read_text())
    assert on_disk == json.loads(json.dumps(claims))
    rows = read_table(out / "runs.csv")
    assert json.loads(json.dumps(judge(rows)[0])) == on_disk
    assert [c["id"] for c in on_disk] == [f"C{i}" for i in range(1, 9)]
    # the files carry the metrics under hycosim run's summary.json names
    header = (out / "runs.csv").read_text().splitlines()[0].split(",")
    assert {"rms_attitude_error_after_onset_rad", "rms_torque_rate_Nm_per_s",
            "active_bound_share", "heldout", "role", "overrides"} <= set(header)
    assert "att" not in header and all(r["heldout"] for r in rows if r["arch"] != "nmpc")
    pq = pytest.importorskip("pyarrow.parquet")
    table = pq.read_table(out / "runs.parquet")
    assert table.num_rows == len(rows)
    short = {v: k for k, v in SUMMARY_NAMES.items()}
    parquet_rows = [{short.get(k, k): v for k, v in r.items()} for r in table.to_pylist()]
    assert json.loads(json.dumps(judge(parquet_rows)[0])) == on_disk


def test_table_holds_one_row_per_run_with_paired_seeds_and_retuned_mpcs(study):
    out, _ = study
    rows = read_table(out / "runs.csv")
    keys = [(r["scenario"], r["arch"], r["tuning"], r["seed"], r["run"]) for r in rows]
    assert len(keys) == len(set(keys))
    nominal = [r for r in rows if r["run"] == "nominal"]
    assert len(nominal) == 1 and nominal[0]["n_seeds"] == 1 and nominal[0]["deterministic"]
    for reg, (scen, _) in plan.REGIMES.items():
        for a in plan.ARCHS:  # every planned run of every architecture, by its overrides
            ran = {r["overrides"] for r in rows if r["scenario"] == scen
                   and r["arch"] == a.key}
            want = {json.dumps(o, sort_keys=True) for _, o in plan.cases(reg, a.key, True)}
            assert want <= ran, (reg, a.key)
        assert (out / "figures" / f"frontier_{reg}.png").is_file()
        archs = {r["arch"] for r in rows if r["scenario"] == scen}
        # (the NMPC runs only where plan.NMPC says)
        assert {a.key for a in plan.ARCHS if a.key != "nmpc"
                or reg in plan.NMPC["regimes"]} <= archs, reg
        seeds = {r["seed"] for r in rows if r["scenario"] == scen}
        assert seeds == set(plan.QUICK_SEEDS)


def test_the_verdicts_say_what_the_frontiers_show(study):
    out, claims = study
    rows = read_table(out / "runs.csv")
    c = {x["id"]: x for x in claims}
    scen = plan.REGIMES["a"][0]
    hyb, mpc = _front(rows, scen, "hybrid"), _front(rows, scen, "mpc")
    if dominance(mpc, hyb)["dominates"]:  # no verdict may then say the hybrid beats MPC
        assert not c["C5"]["holds"] and "the hybrid dominates MPC" not in c["C5"]["measured"]
    # Holm can only take significance away: a verdict the corrected family gives holds
    # uncorrected too
    if c["C5"]["holds"]:
        assert dominance(hyb, mpc)["dominates"]
    assert "factor" in c["C4"]["measured"] and "quadratic" in c["C4"]["measured"]
    assert "projections" in c["C3"]["measured"] and "pre-clip" in c["C3"]["measured"].lower()
    sw = json.loads((out / "switching.json").read_text())
    for reg in plan.REGIMES:
        laws = [s["law"] for s in sw if s["regime"] == reg]
        assert "random time share (null)" in laws and "hybrid vs random at its share" in laws
    report = (out / "REPORT.md").read_text()
    assert report.index("## Frontiers") < report.index("## Switching laws") \
        < report.index("## How the frontiers were found") < report.index("## Failed runs") \
        < report.index("## Claims")
    search = json.loads((out / "search.json").read_text())
    assert search["family"]["method"] == "Holm" and search["family"]["comparisons"] > 0
    conv = {(c["regime"], c["arch"]) for c in search["convergence"]}
    assert conv == {(r, a.key) for r in plan.REGIMES for a in plan.ARCHS
                    if a.key in plan.searched()}
    failed = [r for r in rows if r["status"] == "failed"]
    assert len(search["failed"]) == len(failed)
    for f in failed:  # each failed run is listed with its cause
        assert f["error"] and f["error"] in report
    # Figs. 1-15 (9 and 10 in one), one frontier figure per regime, the search's convergence
    assert len(list((out / "figures").glob("*.png"))) == 13 + len(plan.REGIMES) + 1
    env = json.loads((out / "fault_envelope.json").read_text())
    assert env["budget"] == "quick" and len(env["envelopes"]) == 5
    fault = report[report.index("## Fault envelope under noise"):report.index("## Method")]
    assert f"every one of {env['seeds']} seeds" in fault and "fig13_fault_envelope.png" in fault
    for e in env["envelopes"]:
        assert e["label"] in fault and (e["eta_min"] is None or f"{e['eta_min']:.4g}" in fault)
    events = (out / "events.csv").read_text().splitlines()
    assert events[0] == "run,scenario,seed,t,agent,block,cause"
    import matplotlib.pyplot as plt
    assert plt.get_fignums() == []


def test_set_reaches_every_run_and_is_recorded(study):
    """--set reference.altitude=2.5: the detail runs fly the circle at 2.5 m (the scenarios
    say 2.0), the frontier sweeps and the fault envelope load it, provenance.json and the
    report record it."""
    from hycosim.studies.scenario import load_scenario

    out, _ = study
    assert load_scenario("paper-noise").reference.altitude != 2.5
    for run in ("nominal", "noise", "fault"):
        ref = np.load(out / "runs" / run / "trace.npz")["reference"]
        assert np.allclose(ref[:, 2], 2.5), run
    for reg in plan.REGIMES:
        spec = json.loads((out / "sweeps" / reg / "spec.json").read_text())
        assert spec["set"]["reference.altitude"] == 2.5 and spec["set"]["duration"] == 8.0
    assert json.loads((out / "fault_envelope.json").read_text())["sets"] == SETS
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["set"] == SETS and "--set reference.altitude=2.5" in prov["command"]
    report = (out / "REPORT.md").read_text()
    assert "- --set reference.altitude: 2.5: every run; 0 of " in report


def test_an_unknown_set_key_is_refused_before_anything_runs(tmp_path, capsys):
    from hycosim.automaton.exceptions import ParameterError
    from hycosim.studies.cli import main
    from hycosim.studies.paper.study import run_study

    with pytest.raises(ParameterError, match=r"unknown scenario key `controller\.epz`"):
        run_study(tmp_path / "a", quick=True, sets={"controller.epz": 1})
    assert not (tmp_path / "a").exists()
    assert main(["study", "paper", "--quick", "--out", str(tmp_path / "b"),
                 "--set", "controller.epz=1"]) == 2
    assert "`controller.epz`" in capsys.readouterr().err and not (tmp_path / "b").exists()
