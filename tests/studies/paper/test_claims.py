"""studies/paper/claims.py: each claim's decider reads its thresholds from its Claim (the
numbers are written once), and the plan's scenario tunings come from its grids."""

from __future__ import annotations

from dataclasses import replace

import pytest
from hycosim.studies.paper import claims, plan


def _claim(cid: str) -> claims.Claim:
    return next(c for c in claims.CLAIMS if c.id == cid)


@pytest.mark.parametrize("cid,rows,value", [
    ("C1", [{"run": "nominal", "pos_all": 0.05}], 0.05),
    ("C2", [{"run": "nominal", "late_att_max": 4e-4}], 4e-4),
    ("C6", [{"run": "noise", "formation": 0.15}], 0.15),
    ("C8", [{"run": "noise", "cv": 0.03}, {"run": "nominal", "cv": 0.02}], 0.03),
])
def test_a_claim_holds_exactly_below_its_own_threshold(cid, rows, value):
    c = _claim(cid)
    assert c.decide(rows, c)[1]
    assert c.decide(rows, replace(c, threshold=value * 1.01))[1]
    assert not c.decide(rows, replace(c, threshold=value))[1]


def test_the_claims_are_named_fields_and_their_ids_are_c1_to_c8():
    assert [c.id for c in claims.CLAIMS] == [f"C{i}" for i in range(1, 9)]
    assert _claim("C4").limits == {"convergence_factor": 0.1}
    with pytest.raises(AttributeError):
        _claim("C1").threshold = 1.0  # type: ignore[misc]


def test_the_scenarios_own_tuning_is_the_grids_default_point():
    hybrid = plan.arch("hybrid")
    assert hybrid.default_point == {"controller.hybrid.eps": 7e-4}
    assert hybrid.default_tuning == "eps=0.0007"
    for key, _scen, kind, over in plan.DETAIL:  # the regime runs stand for their grid point
        if over:
            assert over == plan.arch(kind).default_point, key
