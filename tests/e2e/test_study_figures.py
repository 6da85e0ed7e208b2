"""Every figure the quick study writes exists and is a readable PNG of a reader's size;
every figure its claims and its report name is among them; the fault envelope of fewer
than 20 seeds is stated with the survival probability's interval in the JSON, the report
and Fig. 13's run."""

from __future__ import annotations

import json
import re

import pytest
from hycosim.studies.paper import plan

#: What the quick study draws (studies/paper/figures.py), by file name.
FIGURES = ("fig01_nominal_tracking", "fig02_attitude_error", "fig03_control_bounds",
           "fig04_optimiser", "fig05_formation_nominal", "fig06_noise_attitude_error",
           "fig07_formation_noise", "fig08_phase_portrait", "fig09_mpc_vs_hybrid",
           "fig11_hybrid_vs_pid", "fig13_fault_envelope", "fig14_maneuver_bounds",
           "fig15_distances", *(f"frontier_{r}" for r in plan.REGIMES))


def test_every_figure_the_quick_study_writes_exists(study):
    from matplotlib.image import imread

    out, claims = study
    folder = out / "figures"
    for name in FIGURES:
        png = folder / f"{name}.png"
        assert png.is_file(), name
        h, w = imread(png).shape[:2]
        assert w >= 600 and h >= 350, (name, w, h)
    named = {p for c in claims for p in c["figures"]}
    report = (out / "REPORT.md").read_text()
    named |= set(re.findall(r"\((figures/[^)]+\.png)\)", report))
    assert named and all((out / p).is_file() for p in named), sorted(named)
    assert {f"figures/{n}.png" for n in FIGURES if n.startswith("frontier")} <= named


def test_fault_envelope_of_few_seeds_is_stated_with_its_interval(study):
    from scipy.stats import binomtest

    out, _ = study
    env = json.loads((out / "fault_envelope.json").read_text())
    n = env["seeds"]
    assert n < 20
    report = (out / "REPORT.md").read_text()
    fault = report[report.index("## Fault envelope under noise"):report.index("## Method")]
    for e in env["envelopes"]:
        if e["eta_min"] is None:
            continue
        lim = e["limit"]
        ci = binomtest(lim["survived"], n).proportion_ci(method="exact")
        assert lim["survived"] == n and not lim["established"]
        assert lim["p_interval"] == pytest.approx([ci.low, ci.high])
        assert f"{e['eta_min']:.4g} ({n}/{n} seeds survive: P(survive) in " \
               f"[{ci.low:.2f}, 1.00], 95% Clopper-Pearson)" in fault
    assert "is not a limit" in fault
