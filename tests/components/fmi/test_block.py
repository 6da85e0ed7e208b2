"""FMU plants: our C quadrotor FMU against the Python plant, rollback, plant
swapping in the study, and every error path of FMUBlock."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from hycosim.automaton import Diagram, FMUError, ParameterError, SimulationError, simulate
from hycosim.components.fmi.block import FMUBlock
from hycosim.components.quadrotor.plant import QuadrotorParams, QuadrotorPlant, mix
from hycosim.fmus.build import build_fmu

P = QuadrotorParams()
STATES = ["x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "dphi", "dtheta", "dpsi"]
PORTS = dict(inputs={"thrusts": ["T1", "T2", "T3", "T4"], "noise": ["n1", "n2", "n3"],
                     "disturbance": ["d1", "d2", "d3"]}, outputs={"state": STATES})


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus")
    return {v: build_fmu(v, out) for v in (2, 3)}


def _block(path, **kw):
    return FMUBlock("q", path, **{**PORTS, **kw})


@pytest.mark.parametrize("version", [2, 3])
def test_fmu_and_python_plant_agree_over_10_s(fmus, version):
    x0 = np.zeros(12)
    x0[2] = 1.0
    fmu, py = _block(fmus[version], parameters={"z0": 1.0}), QuadrotorPlant("p", P, x0)
    fmu.initialize(0.0)
    py.initialize(0.0)
    rng = np.random.default_rng(version)
    worst = 0.0
    for k in range(1001):
        t = k * 0.01
        fmu.output(t)
        py.output(t)
        worst = max(worst, float(np.max(np.abs(fmu.y["state"] - py.y["state"]))))
        T = P.m * P.g / 4 + rng.uniform(-0.3, 0.3, 4)
        n, d = rng.uniform(-1, 1, 3), rng.uniform(-0.1, 0.1, 3)
        fmu.u.update(thrusts=T, noise=n, disturbance=d)
        f, tau = mix(T, P)
        py.u.update(f_t=np.array([f]), torque=tau, noise=n, disturbance=d)
        if k < 1000:
            fmu.do_step(t, 0.01)
            py.do_step(t, 0.01)
    fmu.close()
    assert worst < 1e-9
    assert np.max(np.abs(py.y["state"][:3])) > 1.0  # the trajectory went somewhere


@pytest.mark.parametrize("version", [2, 3])
def test_rollback_redoes_a_step_with_the_same_numbers(fmus, version):
    b = _block(fmus[version])
    b.initialize(0.0)
    assert b.supports_rollback
    b.u.update(thrusts=np.array([6.0, 4.0, 5.0, 5.5]), noise=np.zeros(3), disturbance=np.zeros(3))
    for k in range(10):
        b.do_step(k * 0.01, 0.01)
    snap = b.get_state()
    assert isinstance(snap, bytes)  # serialised: the FMU's own copy is freed at once
    b.do_step(0.1, 0.01)
    b.output(0.11)
    first = b.y["state"].copy()
    b.set_state(snap)
    b.do_step(0.1, 0.01)
    b.output(0.11)
    assert np.array_equal(first, b.y["state"])
    b.close()


def test_fmu_fails_on_purpose_with_function_status_and_log(fmus):
    b = _block(fmus[2], parameters={"fail_time": 0.05})
    d = Diagram([b])
    for port, n in (("thrusts", 4), ("noise", 3), ("disturbance", 3)):
        d.set_input(f"q.{port}", np.zeros(n))
    with pytest.raises(SimulationError, match=r"failed in block 'q'") as err:
        simulate(d, 0.01, 1.0)
    cause = err.value.__cause__
    assert isinstance(cause, FMUError)
    assert cause.function == "fmi2DoStep" and cause.status == "Error"
    assert any("deliberate failure" in line for line in cause.log)
    assert b._fmu is None  # the instance was freed on the error
    assert len(err.value.trace) == 5


def test_fmi3_error_status_carries_the_log(fmus):
    b = _block(fmus[3], parameters={"fail_time": 0.0})
    b.initialize(0.0)
    with pytest.raises(FMUError, match=r"fmi3DoStep returned Error") as err:
        b.do_step(0.0, 0.01)
    assert "deliberate failure" in str(err.value)


def test_missing_file_not_a_zip_and_no_model_description(tmp_path):
    with pytest.raises(ParameterError, match=r"the FMU '.*nope.fmu' does not exist"):
        FMUBlock("q", tmp_path / "nope.fmu")
    (tmp_path / "text.fmu").write_text("not a zip")
    with pytest.raises(FMUError, match=r"is not an FMU: it is not a zip archive"):
        FMUBlock("q", tmp_path / "text.fmu")
    with zipfile.ZipFile(tmp_path / "empty.fmu", "w") as z:
        z.writestr("readme.txt", "nothing")
    with pytest.raises(FMUError, match=r"it has no modelDescription.xml"):
        FMUBlock("q", tmp_path / "empty.fmu")


def _fmu_with(tmp_path, name, xml):
    p = tmp_path / name
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("modelDescription.xml", xml)
    return p


def test_model_exchange_only_and_wrong_version(tmp_path):
    me = _fmu_with(tmp_path, "me.fmu", """<?xml version="1.0"?>
<fmiModelDescription fmiVersion="2.0" modelName="m" guid="{x}">
  <ModelExchange modelIdentifier="m"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="output"><Real/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="1"/></Outputs></ModelStructure>
</fmiModelDescription>""")
    with pytest.raises(FMUError, match=r"does not provide co-simulation; it provides model "
                                       r"exchange \(use FMUModelExchangeBlock\)"):
        FMUBlock("q", me)
    v1 = _fmu_with(tmp_path, "v1.fmu", """<?xml version="1.0"?>
<fmiModelDescription fmiVersion="1.0" modelName="m" modelIdentifier="m" guid="{x}"
  numberOfContinuousStates="0" numberOfEventIndicators="0">
  <ModelVariables/>
</fmiModelDescription>""")
    with pytest.raises(FMUError, match=r"is an FMI 1.0 model-exchange FMU; FMI 1.0 is "
                                       r"supported for co-simulation only"):
        FMUBlock("q", v1)


def test_mapped_variable_the_fmu_lacks(fmus):
    with pytest.raises(ParameterError, match=r"has no variable 'T5'"):
        FMUBlock("q", fmus[2], inputs={"thrusts": ["T1", "T2", "T3", "T5"]})
    with pytest.raises(ParameterError, match=r"has no variable 'thetta'.*did you mean 'theta'"):
        FMUBlock("q", fmus[2], outputs={"state": ["thetta"]})
    with pytest.raises(ParameterError, match=r"'x' is an output \(continuous\) of the FMU, "
                                             r"not an input or a tunable parameter"):
        FMUBlock("q", fmus[2], inputs={"u": ["x"]})
    with pytest.raises(ParameterError, match=r"has no variable 'tmax'.*did you mean 't_max'"):
        FMUBlock("q", fmus[3], parameters={"tmax": 9.0})


def test_default_ports_come_from_the_model_description(fmus):
    b = FMUBlock("q", fmus[3])
    assert set(b.inputs) == {"T1", "T2", "T3", "T4", "n1", "n2", "n3", "d1", "d2", "d3"}
    assert set(b.outputs) == set(STATES) and all(n == 1 for n in b.outputs.values())


def test_fmu_build_command_and_validation(tmp_path, capsys):
    from fmpy.validation import validate_fmu
    from hycosim.studies.cli import main

    assert main(["fmu", "build", "--out", str(tmp_path)]) == 0
    paths = capsys.readouterr().out.split()
    assert [p.endswith(f"quadrotor-fmi{v}.fmu")
            for v, p in zip((2, 3), paths, strict=True)] == [True, True]
    for p in paths:
        assert validate_fmu(p) == []


def test_run_with_the_fmu_plant_reproduces_the_python_metrics(tmp_path):
    from hycosim.studies.cli import main

    for plant in ("python", "fmu"):
        assert main(["run", "paper-noise", "--plant", plant, "--duration", "8",
                     "--out", str(tmp_path / plant), "--no-figures"]) == 0
    a = json.loads((tmp_path / "python" / "summary.json").read_text())
    b = json.loads((tmp_path / "fmu" / "summary.json").read_text())
    assert b["plant"] == "fmu:quadrotor-fmi2.fmu" and a["plant"] == "python"
    for key, va in a["metrics"].items():
        assert np.allclose(np.array(b["metrics"][key], float), np.array(va, float), rtol=0,
                           atol=1e-6), key
    assert a["switches"] == b["switches"]


def test_python_plant_exported_with_pythonfmu_runs_as_an_fmu(tmp_path):
    pytest.importorskip("pythonfmu")
    from hycosim.fmus.pythonfmu_build import build_python_fmu

    path = build_python_fmu(tmp_path)
    b = FMUBlock("q", path, inputs={"thrusts": ["T1", "T2", "T3", "T4"]},
                 outputs={"state": STATES})
    py = QuadrotorPlant("p", P, disturbance_inputs=False)
    b.initialize(0.0)
    py.initialize(0.0)
    rng = np.random.default_rng(7)
    for k in range(200):
        t = k * 0.01
        b.output(t)
        py.output(t)
        assert np.allclose(b.y["state"], py.y["state"], rtol=0, atol=1e-12)
        T = P.m * P.g / 4 + rng.uniform(-0.3, 0.3, 4)
        b.u["thrusts"] = T
        f, tau = mix(T, P)
        py.u.update(f_t=np.array([f]), torque=tau)
        b.do_step(t, 0.01)
        py.do_step(t, 0.01)
    b.close()


def test_plant_swap_to_another_fmu_with_a_variable_mapping(tmp_path):
    """`hycosim run --plant PATH.fmu`: the pythonfmu FMU has other names and no noise or
    disturbance inputs; the scenario file maps them, and the run matches the Python plant."""
    pytest.importorskip("pythonfmu")
    from hycosim.fmus.pythonfmu_build import build_python_fmu
    from hycosim.studies.cli import main

    path = build_python_fmu(tmp_path)
    states = ", ".join(f'"init_{s}"' for s in STATES)
    sc = tmp_path / "swap.toml"
    sc.write_text(f"""name = "swap"
duration = 3.0
[plant]
fmu_noise = []
fmu_disturbance = []
fmu_initial_states = [{states}]
""")
    for plant in ("python", str(path)):
        out = tmp_path / ("py" if plant == "python" else "fmu")
        assert main(["run", str(sc), "--plant", plant, "--out", str(out), "--no-figures"]) == 0
    a = json.loads((tmp_path / "py" / "summary.json").read_text())
    b = json.loads((tmp_path / "fmu" / "summary.json").read_text())
    assert b["plant"] == "fmu:QuadrotorPy.fmu"
    assert np.allclose(b["metrics"]["rms_position_error_m"], a["metrics"]["rms_position_error_m"],
                       rtol=0, atol=1e-9)
