"""The builder: burst noise on only in its bursts."""

from __future__ import annotations

from dataclasses import replace

import numpy as np


def test_burst_noise_is_on_only_in_its_bursts_and_equal_to_the_plain_noise_there():
    from hycosim.studies.builder import _noise
    from hycosim.studies.scenario import load_scenario

    d = load_scenario("paper-bursts").disturbance
    burst = _noise("n", d, seed=3)
    plain = _noise("p", replace(d, burst_period=0.0), seed=3)
    for k in range(1200):
        t = 0.01 * k
        burst.output(t)
        on = t >= 5.0 - 1e-12 and (t - 5.0 + 1e-12) % 5.0 < 1.0
        assert bool(np.any(burst.y["out"])) == on, t
        if on:  # the same stream, drawn only while on
            plain.output(t)
            assert np.array_equal(burst.y["out"], plain.y["out"])
