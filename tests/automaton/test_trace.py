"""Traces: round trips through npz and csv, and a hybrid trace's monotone time domain."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hycosim.automaton import (
    Diagram,
    Trace,
    simulate,
)

from tests.automaton.engine_blocks import Clock


# -- traces -------------------------------------------------------------------------------------
def test_trace_round_trips_npz_and_csv(tmp_path):
    from hycosim.studies.examples.bouncing_ball import build

    d = Diagram([build("located"), Clock("c")])
    tr = simulate(d, 0.01, 1.5)
    assert tr.jumps and tr.jump_counts["ball"][-1] == len(tr.jumps)
    p = tr.save_npz(tmp_path / "tr.npz")
    back = Trace.load_npz(p)
    assert np.array_equal(back.t, tr.t) and np.array_equal(back["ball.x"], tr["ball.x"])
    assert back.jumps == tr.jumps and back.mode_names == {"ball": ["FALL"]}
    assert np.array_equal(back.jump_counts["ball"], tr.jump_counts["ball"])
    tr.save_csv(tmp_path / "tr.csv")
    back = Trace.load_csv(tmp_path / "tr.csv")
    assert np.array_equal(back.t, tr.t)
    assert np.array_equal(back["ball.x"], tr["ball.x"])
    assert [j.t for j in back.jumps] == [j.t for j in tr.jumps]
    with pytest.raises(KeyError, match=r"no signal 'ball.y'.*did you mean 'ball.x'"):
        tr["ball.y"]


def test_hybrid_trace_time_domain_is_monotone():
    """(t, j) is a hybrid time domain: t non-decreasing, j counts the jumps up to t."""
    from hycosim.studies.examples.bouncing_ball import build

    tr = simulate(Diagram([build("located")]), 0.01, 3.0)
    jt = np.array([j.t for j in tr.jumps])
    assert np.all(np.diff(jt) > 0)
    counted = np.searchsorted(jt, tr.t, side="right")
    assert np.array_equal(counted, tr.jump_counts["ball"])
    assert math.isclose(jt[0], math.sqrt(2 / 9.81), abs_tol=1e-9)
