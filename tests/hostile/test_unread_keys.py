"""Keys that cannot reach the run are refused, not taken without a word: an FMU plant's
key with the Python plant, a controller table the chosen controller does not read, a
disturbance key whose disturbance is off; a sweep refuses to vary such a key, the study
to take it (issue 35)."""

from __future__ import annotations

import re

import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies.cli import main
from hycosim.studies.scenario import load_scenario, refuse_unread, unread_keys
from hycosim.studies.sweep import expand, load_spec


def _err(capsys) -> list[str]:
    return capsys.readouterr().err.splitlines()


@pytest.mark.parametrize("key, why", [
    ("plant.fmu=/nonexistent.fmu",
     r"only the FMU plant reads it \(plant.kind = \"fmu\"\); this run's plant is 'python'; "
     r"the plant keys this run reads: plant.kind, plant.substeps, "),
    ("plant.fmu_parameters.crash_time=1",
     r"only the FMU plant reads it \(plant.kind = \"fmu\"\); this run's plant is 'python'; "),
    ("controller.pd.omega=20",
     r"the controller 'hybrid' reads the tables \[controller.hybrid\], \[controller.mpc\], "
     r"\[controller.tube\], not \[controller.pd\]; choose the controller with "
     r"controller.kind \(--controller\); \[controller.hybrid\]: controller.hybrid.eps, "),
    ("disturbance.burst_on=1",
     r"it acts only with `disturbance.burst_period` set, which is off here; the disturbance "
     r"keys this run reads: disturbance.noise_sigma, "),
    ("disturbance.vertex_start=2",
     r"it acts only with `disturbance.vertex` set, which is off here; "),
])
def test_run_refuses_a_key_that_would_not_reach_the_run(tmp_path, capsys, key, why):
    assert main(["run", "paper-noise", "--set", key, "--out", str(tmp_path / "o")]) == 2
    err = _err(capsys)
    assert len(err) == 1 and re.match(
        rf"hycosim run: error: `--set {re.escape(key.split('=')[0])}` would not reach the run: "
        rf"{why}", err[0]), err
    assert not (tmp_path / "o").exists()


def test_the_same_keys_reach_the_run_where_they_are_read():
    assert unread_keys(load_scenario("paper-noise", {"controller.kind": "pd"}),
                       ["controller.pd.omega", "controller.du_max"]) == {}
    fmu = load_scenario("paper-noise", {"plant.kind": "fmu"})
    assert unread_keys(fmu, ["plant.fmu", "plant.fmu_parameters.m", "plant.fmu_version"]) == {}
    assert list(unread_keys(fmu, ["plant.substeps"])) == ["plant.substeps"]
    named = load_scenario("paper-noise", {"plant.kind": "fmu", "plant.fmu": __file__})
    assert "hycosim's own FMU" in unread_keys(named, ["plant.fmu_version"])["plant.fmu_version"]
    bursts = load_scenario("paper-bursts")
    assert unread_keys(bursts, ["disturbance.burst_on", "disturbance.noise_start"]) == {}
    # the vertex disturbance at the MPC loop's own frequency reads the MPC's table
    vertex = load_scenario("paper-noise", {"controller.kind": "pd", "disturbance.vertex": True})
    assert unread_keys(vertex, ["controller.mpc.q_angle", "controller.tube.lqr_q_angle"]) == {
        "controller.tube.lqr_q_angle": unread_keys(vertex, ["controller.tube.x"])[
            "controller.tube.x"]}
    # the hybrid uses the MPC's and the tube's tables; the PID the tube's
    hyb = load_scenario("paper-noise")
    assert unread_keys(hyb, ["controller.mpc.Np", "controller.tube.lqr_q_angle"]) == {}
    with pytest.raises(ParameterError, match=r"^`--set controller.lqr.q_angle` would not "):
        refuse_unread(hyb, ["controller.mpc.Np", "controller.lqr.q_angle"])


def test_a_sweep_refuses_to_vary_a_key_no_case_reads(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('base = "paper-noise"\nseeds = [1]\n[vary]\n'
                    '"plant.fmu" = ["/a.fmu", "/b.fmu"]\n')
    with pytest.raises(ParameterError, match=r"^the varied key `plant.fmu` would not reach the "
                                             r"run: only the FMU plant reads it "):
        expand(load_spec(spec))


def test_a_sweep_may_vary_a_key_that_some_cases_read(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('base = "paper-noise"\nseeds = [1]\n[vary]\n'
                    '"controller.hybrid.eps" = [0.0005, 0.001]\n'
                    '"controller.kind" = ["hybrid", "mpc"]\n')
    cases, _ = expand(load_spec(spec))
    assert len(cases) == 4


def test_the_study_refuses_a_key_none_of_its_runs_reads(tmp_path, capsys):
    assert main(["study", "paper", "--quick", "--set", "plant.fmu=/x.fmu", "--out",
                 str(tmp_path / "o")]) == 2
    (line,) = _err(capsys)
    assert line.startswith("hycosim study: error: `--set plant.fmu` would not reach the run: "
                           "only the FMU plant reads it "), line
    assert not (tmp_path / "o").exists()


def test_the_study_takes_a_key_some_of_its_runs_read():
    from hycosim.studies.paper.study import _check_sets

    _check_sets({"controller.pd.omega": 25.0, "disturbance.burst_on": 0.5})
