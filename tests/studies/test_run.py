"""``hycosim run``'s result line (``studies/run.py``): the per-agent values it prints."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.studies.run import REPORT_AGENTS, _per_agent_text


@pytest.mark.parametrize("n", [REPORT_AGENTS + 1, REPORT_AGENTS + 2, 101, 4096])
def test_many_agents_give_numpys_median_and_the_worst(n):
    rng = np.random.default_rng(n)
    values: list = rng.random(n).tolist()
    values[2] = None  # a non-finite value counts as the worst
    v = np.array([np.inf if x is None else x for x in values])
    assert _per_agent_text(values, "m") == \
        f"median {np.median(v):.3g} m, worst inf m (agent 2 of {n})"


def test_few_agents_are_listed_each():
    assert _per_agent_text([0.1234, 0.5], "rad") == f"{np.round([0.1234, 0.5], 3)} rad"
