"""Saturated state feedback: clipping onto both bounds and logging each clip."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError, ShapeError
from hycosim.components.control.feedback import SaturatedFeedback


def test_saturated_feedback_clips_onto_both_bounds_and_logs_each_clip():
    blk = SaturatedFeedback("k", [[-10.0, -2.0]], [-1.0], [1.0], [-0.3], [0.3], instances=3,
                            period=0.1)
    blk.initialize(0.0)
    blk.u["x"] = np.array([[0.01, 0.0], [1.0, 0.0], [-0.02, 0.0]])
    blk.output(0.0)
    # K x = -0.1, -10 (rate-clipped from u_prev = 0 to -0.3), 0.2
    assert blk.y["u"][:, 0] == pytest.approx([-0.1, -0.3, 0.2])
    assert blk.clipped.tolist() == [0, 1, 0] and blk.events == [(0.0, 1, "clip")]
    blk.output(0.1)  # the rate bound is measured from the applied -0.3
    assert blk.y["u"][1, 0] == pytest.approx(-0.6) and blk.clipped[1] == 2


@pytest.mark.parametrize("kw, match", [
    (dict(K=[1.0, 2.0]), r"`K` must be a matrix"),
    (dict(u_min=[0.5]), r"`u_min` <= 0 <= `u_max`"),
    (dict(du_min=[-0.1]), r"`du_min` and `du_max` must be given together"),
    (dict(du_min=[0.1], du_max=[0.2]), r"`du_min` <= 0 <= `du_max`"),
])
def test_saturated_feedback_refuses_bad_input(kw, match):
    args = {**dict(K=[[-1.0, -1.0]], u_min=[-1.0], u_max=[1.0], du_min=None, du_max=None),
            **kw}
    with pytest.raises((ParameterError, ShapeError), match=match):
        SaturatedFeedback("k", args.pop("K"), args.pop("u_min"), args.pop("u_max"), **args)
