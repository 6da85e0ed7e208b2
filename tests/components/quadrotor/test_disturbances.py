"""Disturbance sources: per-agent seeded white noise, start times, seeds and bounds."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import (
    Diagram,
    simulate,
)
from hycosim.components.quadrotor.disturbances import ConstantDisturbance, Sinusoid, WhiteNoise


def test_batched_white_noise_gives_each_agent_its_own_seeds_stream_whatever_n():
    """Agent i's samples are default_rng(seed_i).standard_normal, clipped, times sigma (what
    a single-agent source with that seed gives), in a fleet of any size; a second
    initialize rewinds every stream, and get_state / set_state resume one."""
    sigma, clip = np.array([1.0, 0.5, 0.1]), 3.0
    ref = np.clip(np.random.default_rng(42).standard_normal((40, 3)), -clip, clip) * sigma
    for n, seeds in ((1, [42]), (3, [5, 42, 6]), (7, [1, 2, 3, 4, 5, 6, 42])):
        wn = WhiteNoise("n", sigma, instances=n, seeds=seeds, chunk=16)
        k = seeds.index(42)
        for _ in range(2):  # the second pass after initialize: the same numbers
            wn.initialize(0.0)
            got = []
            for step in range(40):
                wn.output(step * 0.01)
                got.append(wn.y["out"][k].copy())
                if step == 20:
                    state = wn.get_state()
            assert np.array_equal(np.array(got), ref), n
        wn.set_state(state)
        wn.output(0.21)
        assert np.array_equal(wn.y["out"][k], ref[21])


def test_disturbance_sources_start_time_seed_and_bound():
    wn = WhiteNoise("n", [0.1, 0.2, 0.0], t_start=0.5, seed=7)
    a = simulate(Diagram([wn]), 0.01, 2.0)["n.out"]
    b = simulate(Diagram([WhiteNoise("n", [0.1, 0.2, 0.0], t_start=0.5, seed=7)]), 0.01,
                 2.0)["n.out"]
    c = simulate(Diagram([WhiteNoise("n", [0.1, 0.2, 0.0], t_start=0.5, seed=8)]), 0.01,
                 2.0)["n.out"]
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.all(a[:50] == 0) and np.all(np.abs(a) <= wn.bound())
    assert np.std(a[50:, 1]) == pytest.approx(0.2, rel=0.15)
    s = Sinusoid("s", [1, 0, 0], [5, 0, 0], t_start=1.0)
    out = simulate(Diagram([s]), 0.01, 2.0)["s.out"][:, 0]
    t = np.arange(201) * 0.01
    assert np.allclose(out, np.where(t >= 1.0, np.sin(2 * np.pi * 5 * (t - 1.0)), 0.0))
    cd = ConstantDisturbance("c", [0.5, -0.2, 0.0], t_start=0.3)
    assert np.array_equal(cd.bound(), [0.5, 0.2, 0.0])
