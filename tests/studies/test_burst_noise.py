"""paper-bursts' noise (disturbance.burst_period / burst_on): white noise on during the
first burst_on s of every burst_period s, a fresh sample every step, zero in between.
(The block once stored its burst period as Block's sample period, so the master sampled
it every 5 s and each burst was one sample held for 5 s.)"""

from __future__ import annotations

import numpy as np
from hycosim.automaton import Diagram, Master
from hycosim.studies.builder import _noise
from hycosim.studies.scenario import load_scenario


def test_a_burst_is_fresh_white_noise_every_step_and_calm_between():
    sc = load_scenario("paper-bursts", {})
    dist = sc.disturbance
    assert (dist.burst_period, dist.burst_on, dist.noise_start) == (5.0, 1.0, 5.0)
    block = _noise("w", dist, seed=3)
    assert block.period is None  # sampled at the master's step
    tr = Master(Diagram([block]), step=sc.dt).run(16.0)
    t, w = tr.t, tr["w.out"]
    phase = (t - dist.noise_start + 1e-12) % dist.burst_period
    on = (t >= dist.noise_start - 1e-12) & (phase < dist.burst_on)
    assert on.sum() == 300  # bursts [5, 6), [10, 11), [15, 16) at 100 Hz
    assert np.all(w[~on] == 0.0)
    burst = w[on]
    # a new sample every step: no two consecutive samples alike, the spread the sigma's
    # (3, 3, 0.1 rad/s^2 clipped at 3 sigma), the steps uncorrelated
    assert np.all(np.diff(burst, axis=0) != 0.0)
    np.testing.assert_allclose(burst.std(axis=0), dist.noise_sigma, rtol=0.2)
    assert np.all(np.abs(burst) <= 3.0 * np.array(dist.noise_sigma) + 1e-12)
    lag1 = [np.corrcoef(burst[:-1, j], burst[1:, j])[0, 1] for j in range(3)]
    assert np.all(np.abs(lag1) < 0.25)
