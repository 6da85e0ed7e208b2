"""The study report: the fault interval (exact binomial) and the opening's answer."""

from __future__ import annotations

import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies.paper import fault
from hycosim.studies.paper.report import _LINE, answer, fault_findings, fault_rows, verdict_line
from scipy.stats import binomtest


@pytest.mark.parametrize("n", [1, 3, 4, 12, 20, 57])
@pytest.mark.parametrize("confidence", [0.9, 0.95, 0.99])
def test_interval_is_binomtests_exact_interval(n, confidence):
    for k in range(n + 1):
        ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="exact")
        lo, hi = fault.survival_interval(k, n, confidence)
        assert lo == pytest.approx(ci.low, abs=1e-12) and hi == pytest.approx(ci.high, abs=1e-12)


def test_interval_of_every_seed_surviving_is_the_closed_form():
    """k = n: the lower end is (alpha / 2)^(1/n) exactly; 4 of 4 gives 0.398."""
    for n in (1, 4, 12, 20):
        lo, hi = fault.survival_interval(n, n)
        assert lo == pytest.approx(0.025 ** (1 / n), rel=1e-12) and hi == 1.0
    assert fault.survival_interval(4, 4)[0] == pytest.approx(0.3976, abs=1e-4)


@pytest.mark.parametrize("args, match", [
    ((1, 0), r"`seeds` must be a positive int; got 0\."),
    ((1, 2.0), r"`seeds` must be a positive int; got 2\.0\."),
    ((5, 4), r"`survived` must be an int in \[0, 4\]; got 5\."),
    ((-1, 4), r"`survived` must be an int in \[0, 4\]; got -1\."),
    ((True, 4), r"`survived` must be an int in \[0, 4\]; got True\."),
    ((1, 4, 1.0), r"`confidence` must be a float in \(0, 1\); got 1\.0\."),
    ((1, 4, 95), r"`confidence` must be a float in \(0, 1\); got 95\."),
])
def test_interval_refuses_bad_input(args, match):
    with pytest.raises(ParameterError, match=match):
        fault.survival_interval(*args)


def _env(seeds: int) -> dict:
    """A synthetic envelope result of ``seeds`` seeds: one configuration bisected to
    eta 0.5951 (every seed) with a loss at 0.5931 (one seed lost)."""
    pts = [{"eta": 0.5931, "p_survive": (seeds - 1) / seeds, "losses": [{"seed": 1}]},
           {"eta": 0.5951, "p_survive": 1.0, "losses": []},
           {"eta": 0.8, "p_survive": 1.0, "losses": []}]
    env = fault._with_intervals({"eta_min": 0.5951, "eta_lost": 0.5931, "points": pts},
                                seeds)
    lim = {"physical": 0.5737, "box": 0.7143, "tightened": 0.8204}
    return {"budget": "study", "seeds": seeds, "after_fault_s": 20.0, "tol": 2e-3,
            "quick": False, "sets": {}, "noise_sigma": [1.0, 1.0, 0.1], "agent": 1,
            "t_fault_s": 10.0, "limits": [lim, lim],
            "closed_form": {"yaw_bound_Nm": 0.03, "yaw_margin_Nm": 0.005,
                            "yaw_per_rotor_Nm": 0.1, "tightened": 0.8, "box": 0.77,
                            "physical": 0.57},
            "before_fix": fault.BEFORE_FIX,
            "envelopes": [{"label": "hybrid, allocation (estimated eta)",
                           "controller": "hybrid",
                           "overrides": {"controller.allocation": "estimated"}, "rotor": 0,
                           "bracket": [0.56, 0.8], **env, "wall_time_s": 3.0}]}


def test_fewer_than_twenty_seeds_state_the_limit_with_its_interval(tmp_path):
    res = _env(4)
    e = res["envelopes"][0]
    lo = binomtest(4, 4).proportion_ci(method="exact").low
    assert e["limit"]["survived"] == 4 and e["limit"]["seeds"] == 4
    assert not e["limit"]["established"] and "Clopper-Pearson" in e["limit"]["method"]
    assert e["limit"]["p_interval"] == pytest.approx([lo, 1.0])
    assert [p["survived"] for p in e["points"]] == [3, 4, 4]
    text = fault.limit_text(e)
    assert text == f"0.5951 (4/4 seeds survive: P(survive) in [{lo:.2f}, 1.00], 95% " \
                   f"Clopper-Pearson)"
    head, rows = fault_rows(res)
    assert rows[0][2] == text and rows[0][3] == "0.5931 (3/4)"
    assert "fewer than 20 seeds" in head[2]
    findings = " ".join(fault_findings(res))
    assert "is not a limit" in findings and f"[{lo:.2f}, 1]" in findings
    assert f"down to eta {text}" in findings
    png = fault.plot_fault_envelope(res, tmp_path / "f13.png")
    assert png.stat().st_size > 10_000


def test_twenty_seeds_report_the_limit_as_before():
    res = _env(20)
    e = res["envelopes"][0]
    assert e["limit"]["established"] and fault.limit_text(e) == "0.5951"
    head, rows = fault_rows(res)
    assert rows[0][2] == "0.5951" and "fewer than" not in head[2]
    assert "is not a limit" not in " ".join(fault_findings(res))


def test_no_surviving_eta_has_no_limit():
    env = fault._with_intervals({"eta_min": None, "points": [
        {"eta": 0.8, "p_survive": 0.5, "losses": []}], "note": "loses a seed at 0.8"}, 2)
    assert env["limit"] is None and fault.limit_text(env) == "-"
    assert env["points"][0]["p_interval"] == pytest.approx(
        list(binomtest(1, 2).proportion_ci(method="exact")))


def _claim(cid, holds, measured, **kw):
    return {"id": cid, "statement": f"statement of {cid}", "holds": holds,
            "measured": measured, **kw}


def test_the_answer_names_what_holds_and_what_does_not():
    claims = [_claim("C1", True, "x 1"), _claim("C2", False, "y 2"), _claim("C3", True, "z")]
    text = answer(claims, 12, False)
    assert text.startswith("In our reproduction 2 of the paper's 3 claims hold (C1, C3) and "
                           "1 do not: C2, statement of C2.")
    assert "12 paired seeds" in text and "--quick" not in text
    assert "--quick" in answer(claims, 3, True)
    assert "do not" not in answer([_claim("C1", True, "x")], 1, False)


def test_a_verdict_field_is_used_as_it_is():
    c = _claim("C1", False, "long text; more", verdict="the hybrid  does not\nwin")
    assert verdict_line(c) == "the hybrid does not win"


def test_the_line_is_the_failing_reason_without_asides():
    c = _claim("C4", False, "solver failures 0 (95 % CI 0 .. 0, n = 12); by cause: none. "
                            "Fig. 4: the step converges linearly, factor 0.76 (cost ratio), "
                            "not quadratically")
    assert verdict_line(c) == ("Fig. 4: the step converges linearly, factor 0.76, not "
                               "quadratically")
    held = _claim("C2", True, "max abs(e_Theta) 1e-6 (n = 1, deterministic) rad; more")
    assert verdict_line(held) == "max abs(e_Theta) 1e-6 rad"


def test_a_long_clause_is_cut_at_a_word_within_a_line():
    words = " ".join(f"word{i}" for i in range(80))
    line = verdict_line(_claim("C5", True, f"{words}; second"))
    assert len(line) <= _LINE + 4 and line.endswith(" ...") and line.startswith("word0 word1")
    # a long clause with a heading keeps what follows it
    c = _claim("C5", False, "frontiers " + "x " * 80 + "over tunings: (a) noise: neither "
                            "dominates; (b) bounds: the hybrid dominates")
    assert verdict_line(c) == "noise: neither dominates"
