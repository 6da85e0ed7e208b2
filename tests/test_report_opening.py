"""The study report's opening: the answer paragraph counts and names the claims that hold
and those that do not, and each claim's one-line verdict is its own ``verdict`` where the
claims give one, else cut from what was measured - a failing claim's reason, without the
asides, never longer than a line."""

from __future__ import annotations

from hycosim.studies.paper.report import _LINE, answer, verdict_line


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
