"""Simulation runs are deterministic and seeded."""

from __future__ import annotations


def test_run_is_deterministic_and_seeded(tmp_path):
    from hycosim.studies.scenario import load_scenario
    from hycosim.studies.simulation import simulate_scenario

    def summary(seed):
        sc = load_scenario("paper-noise", {"duration": 6.0, "seed": seed})
        s = simulate_scenario(sc)[1]
        s.pop("wall_time_s")
        s.pop("solver")
        return s

    a, b, c = summary(1), summary(1), summary(2)
    assert a == b and a["metrics"] != c["metrics"]
    assert a["metrics"]["constraint_violations"] == 0
