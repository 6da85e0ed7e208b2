"""The fleet diagram (one block per stage, (N, k) ports) against the per-agent
reference diagram: the same trace, modes and switching instants."""

import numpy as np
import pytest

from studies.run import simulate_scenario
from studies.scenario import load_scenario

SIGNALS = ("state", "torque_cmd", "torque", "thrusts", "attitude_ref", "f_t", "mode")


@pytest.mark.parametrize("scenario, controller, duration", [
    ("paper-nominal", "hybrid", 8.0), ("paper-noise", "hybrid", 14.0),
    ("paper-fault", "hybrid", 14.0), ("paper-noise", "tube", 6.0),
    ("paper-noise", "pid", 6.0), ("paper-fault", "pid-attitude", 12.0)])
def test_fleet_equals_agents(scenario, controller, duration):
    sc = load_scenario(scenario, {"duration": duration})
    fl, sf, _ = simulate_scenario(sc, controller, layout="fleet")
    ag, sa, _ = simulate_scenario(sc, controller, layout="agents")
    n = sc["formation"]["agents"]
    for i in range(n):
        for s in SIGNALS:
            a, b = fl[f"agent{i}.{s}"], ag[f"agent{i}.{s}"]
            scale = max(1.0, float(np.abs(b).max()))
            assert np.abs(a - b).max() <= 1e-9 * scale, (i, s)
    assert sf["switches"] == sa["switches"]
    assert sf["solver"] == sa["solver"]
    if scenario == "paper-noise" and controller == "hybrid":
        assert len(sf["switches"]) > 20  # the switching instants are really compared
