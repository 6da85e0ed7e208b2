"""The fleet diagram (one block per stage, (N, k) ports) against the per-agent
reference diagram: the same trace, modes and switching instants."""

from dataclasses import replace

import numpy as np
import pytest
from hycosim.studies.scenario import load_scenario
from hycosim.studies.simulation import simulate_scenario

SIGNALS = ("state", "torque_cmd", "torque", "thrusts", "attitude_ref", "f_t", "mode")


@pytest.mark.parametrize("scenario, controller, duration", [
    ("paper-nominal", "hybrid", 8.0), ("paper-noise", "hybrid", 14.0),
    ("paper-fault", "hybrid", 14.0), ("paper-noise", "tube", 6.0),
    ("paper-noise", "pid", 6.0), ("paper-fault", "pid-attitude", 12.0)])
def test_fleet_equals_agents(scenario, controller, duration):
    sc = load_scenario(scenario, {"duration": duration})
    fl, sf, _ = simulate_scenario(sc, controller, layout="fleet")
    ag, sa, _ = simulate_scenario(sc, controller, layout="agents")
    n = sc.formation.agents
    for i in range(n):
        for s in SIGNALS:
            a, b = fl[f"agent{i}.{s}"], ag[f"agent{i}.{s}"]
            scale = max(1.0, float(np.abs(b).max()))
            assert np.abs(a - b).max() <= 1e-9 * scale, (i, s)
    assert sf["switches"] == sa["switches"]
    assert sf["solver"] == sa["solver"]
    if scenario == "paper-noise" and controller == "hybrid":
        assert len(sf["switches"]) > 20  # the switching instants are really compared


def test_compiled_plant_kernel_agrees_with_numpy():
    """The fleet plant's C kernel (the FMU's model) against the numpy RK4, 1e-12."""
    from hycosim.components.quadrotor.plant import QuadrotorFleet, QuadrotorParams

    fast = QuadrotorFleet("p", 8, QuadrotorParams(), np.zeros((8, 12)), substeps=3,
                          array_ports=True, kernel="auto")
    if fast.kernel != "c":
        pytest.skip("no C compiler: the numpy path is the only one")
    ref = QuadrotorFleet("p", 8, QuadrotorParams(), np.zeros((8, 12)), substeps=3,
                         array_ports=True, kernel="numpy")
    rng = np.random.default_rng(4)
    for b in (fast, ref):
        b.initialize(0.0)
    for k in range(400):
        u = {"f_t": 19.62 + rng.normal(size=(8, 1)), "torque": rng.normal(scale=0.02, size=(8, 3)),
             "noise": rng.normal(size=(8, 3)), "disturbance": rng.normal(scale=0.1, size=(8, 3))}
        for b in (fast, ref):
            b.u.update(u)
            b.do_step(0.01 * k, 0.01)
    assert np.abs(fast.x - ref.x).max() <= 1e-12 * max(1.0, np.abs(ref.x).max())
    assert np.abs(ref.x[:, 6:9]).max() > 0.1  # the attitudes really moved


def test_kernel_choice_is_checked():
    from hycosim.automaton import ParameterError
    from hycosim.components.quadrotor.plant import QuadrotorFleet

    with pytest.raises(ParameterError, match=r"`kernel` must be 'auto', 'c' or 'numpy'; "
                                             r"got 'fortran'"):
        QuadrotorFleet("p", 2, kernel="fortran")


def test_offset_free_attitude_control_removes_the_fault_offset():
    """A rotor at 85 % (inside the trim limit of 71 %) is a constant torque disturbance:
    without the estimate the MPC/tube leave a steady attitude offset, with it none."""
    late = {}
    for offset_free in (False, True):
        sc = load_scenario("paper-fault", {"duration": 20.0,
                                           "controller.offset_free": offset_free})
        sc = replace(sc, fault=(replace(sc.fault[0], eta=0.85),))
        tr, s, _ = simulate_scenario(sc, "hybrid")
        e = tr["agent1.state"][:, 6:9] - tr["agent1.attitude_ref"]
        late[offset_free] = float(np.abs(e[tr.t > 17.0]).max())
        assert s["metrics"]["constraint_violations"] == 0
    assert late[True] < 1e-5 and late[False] > 5e-3


def test_offset_free_fleet_equals_agents():
    sc = load_scenario("paper-fault", {"duration": 12.0, "controller.offset_free": True})
    fl, sf, _ = simulate_scenario(sc, "hybrid", layout="fleet")
    ag, sa, _ = simulate_scenario(sc, "hybrid", layout="agents")
    for i in range(4):
        assert np.abs(fl[f"agent{i}.state"] - ag[f"agent{i}.state"]).max() < 1e-9
    assert sf["switches"] == sa["switches"]


@pytest.mark.parametrize("scenario, controller", [("paper-noise", "hybrid"),
                                                  ("paper-fault", "hybrid"),
                                                  ("paper-noise", "pid")])
def test_seeds_in_one_fleet_equal_separate_runs(scenario, controller):
    """Monte Carlo as one fleet of independent copies gives each seed's own run."""
    from hycosim.studies.simulation import simulate_seeds

    sc = load_scenario(scenario, {"duration": 12.0})
    seeds = [3, 1, 7]
    runs, info = simulate_seeds(sc, seeds, controller)
    assert info.topology.n == 12
    for seed, (tr, s) in zip(seeds, runs, strict=True):
        one, s1, _ = simulate_scenario(load_scenario(scenario, {"duration": 12.0,
                                                                "seed": seed}), controller)
        for i in range(4):
            for sig in SIGNALS:
                a, b = tr[f"agent{i}.{sig}"], one[f"agent{i}.{sig}"]
                assert np.abs(a - b).max() <= 1e-9 * max(1.0, float(np.abs(b).max())), (seed, sig)
        assert s["seed"] == seed and s["switches"] == s1["switches"]
        assert s["solver"] == s1["solver"] and s["control"] == s1["control"]
        for k, v in s1["metrics"].items():
            assert np.allclose(s["metrics"][k], v, rtol=1e-9, atol=1e-12), k
        assert [t["edges"] for t in s["topologies"]] == [t["edges"] for t in s1["topologies"]]
    if controller == "hybrid" and scenario == "paper-noise":
        assert len({len(s["switches"]) for _, s in runs}) > 1  # the seeds really differ


def test_seeds_need_the_fleet_and_no_sensing_range():
    from hycosim.automaton import ParameterError
    from hycosim.studies.simulation import simulate_seeds

    sc = load_scenario("paper-noise", {"duration": 1.0, "formation.sensing_range": 5.0})
    with pytest.raises(ParameterError, match=r"`seeds` \(replicas in one fleet\) needs "
                                             r"layout='fleet' and no `formation.sensing_range`"):
        simulate_seeds(sc, [1, 2])
