"""The study's table joins with hycosim sweep: one stored frontier row of a (quick) study's
runs.csv, rerun by ``hycosim sweep`` from a spec written from that row alone (its
scenario, architecture, overrides and seed, the study's --duration), gives the row's
numbers; and every claim in claims.json has its one-line verdict."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import pytest
from hycosim.studies.paper import plan
from hycosim.studies.paper.claims import verdict_line
from hycosim.studies.paper.runs import SUMMARY_NAMES, read_table

from tests.helpers import ROOT

DURATION = 6.0


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from hycosim.studies.paper.study import run_study

    out = tmp_path_factory.mktemp("rerun") / "quick-study"
    return out, run_study(out, duration=DURATION, quick=True)


def _agents_mean(row: dict, name: str) -> float:
    vals = [float(v) for k, v in row.items() if k.startswith(f"{name}[")]
    return sum(vals) / len(vals)


@pytest.mark.parametrize("regime, arch", [("a", "mpc"), ("e", "hybrid")])
def test_a_stored_frontier_row_reruns_through_hycosim_sweep(study, tmp_path, regime, arch):
    import tomli_w
    from hycosim.studies.cli import main

    out, _ = study
    rows = [r for r in read_table(out / "runs.csv") if r["regime"] == regime
            and r["arch"] == arch and r["role"] == "frontier"]
    assert rows, "the stored frontier ran in the study"
    row = rows[len(rows) // 2]
    assert row["heldout"] and row["seed"] in plan.QUICK_SEEDS
    spec = {"base": row["scenario"], "seeds": [row["seed"]],
            "metrics": [SUMMARY_NAMES["att"], SUMMARY_NAMES["dtau"]],
            "set": {"duration": DURATION, "controller.kind": plan.arch(arch).kind,
                    **json.loads(row["overrides"])}}
    (tmp_path / "rerun.toml").write_text(tomli_w.dumps(spec))
    assert main(["sweep", str(tmp_path / "rerun.toml"), "--out", str(tmp_path / "sw"),
                 "--workers", "1", "--no-figures"]) == 0
    with open(tmp_path / "sw" / "runs.csv", newline="") as f:
        (got,) = list(csv.DictReader(f))
    assert got["status"] == row["status"] == "ok"
    # the study ran the row's seed inside a fleet of its seeds: each copy equals its own
    # run to 1e-9 (the sweep's batch rule)
    for short in ("att", "dtau"):
        assert _agents_mean(got, SUMMARY_NAMES[short]) == pytest.approx(row[short], rel=1e-9)


def test_every_claim_carries_its_one_line_verdict(study):
    out, claims = study
    on_disk = json.loads((out / "claims.json").read_text())
    for c in on_disk:
        v = c["verdict"]
        assert v and "\n" not in v and len(v) <= 160
        assert v == verdict_line({k: x for k, x in c.items() if k != "verdict"})


def test_the_provenance_gives_the_studys_cpu_per_agent_step_and_by_phase(tmp_path):
    # from the command line, as the study is run: in a longer-lived process (this one) the
    # children of earlier work reaped during the study land in its CPU (getrusage cannot
    # tell them apart), and the phases could not add up to it
    out = tmp_path / "study"
    subprocess.run([sys.executable, "-m", "hycosim.studies.cli", "study", "paper", "--quick",
                    "--duration", "3", "--out", str(out)], cwd=ROOT, check=True,
                   env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True)
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["compute_total"]["phases_cpu_s"]["start-up: imports, options (this process)"] > 0
    for rec in (prov["compute"], prov["compute_total"]):
        assert rec["agent_steps"] > 0 and rec["cpu_s"] > 0
        assert rec["cpu_us_per_agent_step"] == pytest.approx(
            1e6 * rec["cpu_s"] / rec["agent_steps"], rel=1e-2)
    phases = prov["compute_total"]["phases_cpu_s"]
    assert {"detail runs (this process's main thread)",
            "sweep workers (start-up, the runs, their metrics)",
            "sweep runs (their own CPU, in the workers)",
            "fault envelope workers (start-up, the runs)"} <= set(phases)
    # the sweep runs are a part of their workers' CPU; the phases but that part are the
    # study's CPU (the rest: the moments between them, within a second or two)
    runs = phases["sweep runs (their own CPU, in the workers)"]
    assert runs <= phases["sweep workers (start-up, the runs, their metrics)"] + 0.1
    parts = sum(phases.values()) - runs
    assert 0.8 * prov["compute_total"]["cpu_s"] <= parts <= prov["compute_total"]["cpu_s"] + 1
