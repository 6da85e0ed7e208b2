"""The regimes of issue 32: W's worst-case disturbance, model mismatch keys, the state-bound
wiring of the MPC family and the run's mechanism metrics."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import ParameterError, ShapeError
from hycosim.components.quadrotor.disturbances import VertexSquareWave, most_sensitive_frequency
from hycosim.components.quadrotor.mixer import CommandDelay
from hycosim.studies.builder import build, controllers, vertex_frequencies
from hycosim.studies.scenario import load_scenario
from hycosim.studies.simulation import simulate_scenario


def test_vertex_square_wave_sits_on_the_vertices_and_is_seeded():
    a = [3.0, 3.0, 0.3]
    src = VertexSquareWave("v", a, [0.5, 1.0, 2.0], instances=4, seed=7)
    again = VertexSquareWave("v", a, [0.5, 1.0, 2.0], instances=4, seed=7)
    other = VertexSquareWave("v", a, [0.5, 1.0, 2.0], instances=4, seed=8)
    outs = []
    for t in np.arange(0, 4, 0.01):
        for s in (src, again, other):
            s.output(t)
        np.testing.assert_array_equal(np.abs(src.y["out"]), np.broadcast_to(a, (4, 3)))
        np.testing.assert_array_equal(src.y["out"], again.y["out"])
        outs.append((src.y["out"].copy(), other.y["out"].copy()))
    assert any((x != y).any() for x, y in outs)
    # it switches at its frequency: axis 2 (2 Hz) changes sign 4 times per second
    sign = np.array([o[0][0, 2] for o in outs])
    assert 14 <= np.count_nonzero(np.diff(sign)) <= 16
    np.testing.assert_array_equal(src.bound(), a)
    with pytest.raises(ParameterError, match="`frequency` > 0 per axis"):
        VertexSquareWave("v", a, [0.0, 1.0, 1.0])
    with pytest.raises(ShapeError, match="`seeds` must hold 2 seeds; got 1"):
        VertexSquareWave("v", a, 1.0, instances=2, seeds=[1])


def test_most_sensitive_frequency_finds_a_resonance():
    """A lightly damped discrete oscillator under u = 0 (Kx = Ku = 0): the peak of
    |e/w| is at its natural frequency (computed independently from its poles)."""
    dt, f0, zeta = 0.01, 3.0, 0.02
    w0 = 2 * np.pi * f0
    A = np.array([[1.0, dt], [-w0 ** 2 * dt, 1.0 - 2 * zeta * w0 * dt]])
    B = np.array([[0.0], [dt]])
    f, gain = most_sensitive_frequency(A, B, np.zeros((1, 2)), np.zeros((1, 1)), [0.0, dt],
                                       [1.0, 0.0], dt, points=20000)
    pole = np.linalg.eigvals(A)[0]
    f_pole = abs(np.angle(pole)) / (2 * np.pi * dt)
    assert f == pytest.approx(f_pole, rel=0.01)
    dc = abs(np.linalg.solve(np.eye(2) - A, [0.0, dt])[0])  # the same map at z = 1
    assert gain > 5.0 * dc


def test_mismatch_keys_reach_the_plant_not_the_designs():
    sc = load_scenario("regime-mismatch")
    d, info = build(sc)
    plant = d.blocks["plant"]
    assert plant.params.Ixx == info.params.Ixx
    heavy = load_scenario("regime-mismatch", overrides={"plant.inertia_scale": [1.3, 1.0, 2.0]})
    d3, info3 = build(heavy)
    assert d3.blocks["plant"].params.Izz == pytest.approx(2.0 * info3.params.Izz)
    assert isinstance(d.blocks["delay"], CommandDelay)
    sc2 = load_scenario("paper-noise", overrides={"plant.rotor_lag": 0.01})
    d2, _ = build(sc2)
    assert d2.blocks["mixer"].motor_tau == 0.01
    with pytest.raises(ParameterError, match="plant.input_delay"):
        load_scenario("paper-noise", overrides={"plant.input_delay": 2})
    with pytest.raises(ParameterError, match="plant.inertia_scale"):
        load_scenario("paper-noise", overrides={"plant.inertia_scale": [1.0, -1.0, 1.0]})


def test_command_delay_is_one_sample():
    blk = CommandDelay("d", (2, 3))
    blk.initialize(0.0)
    blk.output(0.0)
    assert (blk.y["out"] == 0).all()
    blk.u["in"] = np.ones((2, 3))
    blk.do_step(0.0, 0.01)
    blk.output(0.01)
    assert (blk.y["out"] == 1).all()


def test_state_bounds_wire_into_the_mpc_family():
    sc = load_scenario("regime-worst-case")
    mpc, tube, _, _ = controllers(sc, build(sc)[1].params)
    assert mpc.soft and mpc.p == 3 and not tube.nominal.soft
    np.testing.assert_allclose(tube.nominal.y_hi, np.array([0.0042, 0.0042, 0.0005])
                               - tube.y_margin)
    f = vertex_frequencies(sc, build(sc)[1].params)
    assert (f > 0).all()


def test_worst_case_regime_the_mpc_leaves_the_bound_the_tube_keeps_it():
    """regime-worst-case, seed 1: the summary's state_constraint_violations > 0 for the
    MPC and 0 for the tube (no fallback, no projection); active_bound_share is the
    active steps over the agent-steps."""
    sc = load_scenario("regime-worst-case")
    out = {}
    for kind in ("mpc", "tube"):
        _, summary, _ = simulate_scenario(sc, kind, progress=False)
        out[kind] = summary
    m = out["mpc"]["metrics"]
    assert m["state_constraint_violations"] > 100
    t = out["tube"]["metrics"]
    assert t["state_constraint_violations"] == 0
    assert out["tube"]["solver"]["fallbacks"] == 0
    assert out["tube"]["solver"]["tube_inputs_projected"] == 0
    steps = out["mpc"]["steps"]
    assert m["active_bound_share"] == m["active_bound_steps"] / (steps * 4)


def test_hycosim_run_reports_the_regimes_mechanism(tmp_path):
    """`hycosim run regime-bounds` and `regime-worst-case` (the command line, as a user
    runs them): the summary carries the mechanism each regime is for, and the result
    line says it."""
    import json
    import subprocess
    import sys

    def run(name: str, kind: str) -> tuple[dict, str]:
        out = tmp_path / f"{name}-{kind}"
        p = subprocess.run([sys.executable, "-m", "hycosim.studies.cli", "run", name,
                            "--controller", kind, "--out", str(out), "--no-figures"],
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        return json.loads((out / "summary.json").read_text()), p.stdout

    bounds, text = run("regime-bounds", "mpc")
    assert bounds["metrics"]["active_bound_share"] >= 0.10
    assert "on a bound" in text and "state-bound" not in text  # it has no state bounds
    assert bounds["metrics"]["state_constraint_violations"] == 0
    assert bounds["bounds"]["attitude_error"] == [0.0] * 6
    mpc, text = run("regime-worst-case", "mpc")
    tube, _ = run("regime-worst-case", "tube")
    assert mpc["metrics"]["state_constraint_violations"] > 0
    assert f"state-bound violations {mpc['metrics']['state_constraint_violations']}" in text
    assert tube["metrics"]["state_constraint_violations"] == 0
    assert mpc["bounds"]["attitude_error"] == [0.0042, 0.0042, 0.0005, 0.0, 0.0, 0.0]
    assert mpc["worst_case"]["amplitude_rad_per_s2"] == [3.0, 3.0, 0.3]
    assert len(mpc["worst_case"]["frequency_Hz"]) == 3
