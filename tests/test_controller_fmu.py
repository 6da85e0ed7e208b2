"""The attitude controller of a scenario exported as an FMU (studies.controller_fmu,
hycosim fmu export-controller): fmpy validate, and the round trip: our quadrotor FMU
and the controller FMU wired in an .ssp, run through Diagram.from_ssp, against the
Python attitude loop of one agent on the same plant FMU."""

from __future__ import annotations

import numpy as np
import pytest

from automaton import Constant, Diagram, Master, ParameterError
from components.fmi.block import FMUBlock
from components.quadrotor.attitude import AttitudeError, attitude_switch
from components.quadrotor.mixer import Mixer
from components.quadrotor.plant import QuadrotorParams
from fmus.build import build_fmu
from studies.cli import main
from studies.paper.formation_diagram import controllers
from studies.run import ATTITUDE_ERROR_LIMIT_RAD
from studies.scenario import load_scenario

pytest.importorskip("pythonfmu")

STATES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "dphi", "dtheta", "dpsi")
TILT = {"phi0": 0.03, "theta0": -0.02, "psi0": 0.05, "z0": 2.0}  # rad; the loop must level it
DURATION = 3.0  # s: MPC, the switch to TUBE after the 0.5 s dwell, and back


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("ctrl_fmus")
    assert main(["fmu", "export-controller", "paper-nominal", "--out", str(out)]) == 0
    return build_fmu(2, out), out / "hycosim_attitude_paper-nominal_hybrid.fmu"


def _python_loop(plant_fmu) -> Master:
    sc = load_scenario("paper-nominal")
    P, c, dt = QuadrotorParams(), sc["controller"], sc["dt"]
    mpc, tube, _, _ = controllers(sc, P)
    d = Diagram()
    d.add(FMUBlock("plant", plant_fmu, inputs={"thrusts": ["T1", "T2", "T3", "T4"]},
                   outputs={"state": list(STATES)}, parameters=TILT))
    d.add(Constant("ref", np.zeros(3)))
    d.add(Constant("f_t", [P.m * P.g]))
    d.add(AttitudeError("err", dt))
    d.add(attitude_switch("ctrl", mpc, tube, dt, eps=c["eps"], hysteresis=c["hysteresis"],
                          dwell=c["dwell"]))
    d.add(Mixer("mixer", P))
    for src, dst in (("plant.state", "err.state"), ("ref.out", "err.attitude_ref"),
                     ("err.xi", "ctrl.x"), ("f_t.out", "mixer.f_t"), ("ctrl.u", "mixer.torque"),
                     ("mixer.thrusts", "plant.thrusts")):
        d.connect(src, dst)
    return Master(d, dt)


def test_exported_controller_passes_fmpy_validate(fmus):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmus[1])) == []
    assert FMUBlock("c", fmus[1]).feedthrough  # outputs from this sample's inputs


def test_round_trip_two_fmus_in_an_ssp_match_the_python_attitude_loop(fmus, tmp_path):
    plant_fmu, ctrl_fmu = fmus
    d = Diagram()
    d.add(FMUBlock("plant", plant_fmu, inputs={f"T{i}": f"T{i}" for i in range(1, 5)},
                   parameters=TILT))
    d.add(FMUBlock("ctrl", ctrl_fmu, inputs={s: s for s in STATES}))
    for s in STATES:
        d.connect(f"plant.{s}", f"ctrl.{s}")
    for i in range(1, 5):
        d.connect(f"ctrl.T{i}", f"plant.T{i}")
    system = Diagram.from_ssp(d.to_ssp(tmp_path / "loop.ssp"))
    assert sorted(system.blocks) == ["ctrl", "plant"]  # both FMUs, no Python block
    got = Master(system, 0.01).run(DURATION)
    want = _python_loop(plant_fmu).run(DURATION)
    X = np.column_stack([got[f"plant.{s}"][:, 0] for s in STATES])
    np.testing.assert_allclose(X, want["plant.state"], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(got["ctrl.mode"].ravel(), want.modes["ctrl"].ravel())
    assert 0 < want.modes["ctrl"].sum() < len(want.t)  # both modes were used
    att = np.abs(X[:, 6:9])
    assert att.max() < ATTITUDE_ERROR_LIMIT_RAD and att[-1].max() < 1e-6


def test_export_controller_errors(tmp_path, capsys):
    assert main(["fmu", "export-controller", "no-such-scenario", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.splitlines()[0].startswith(
        "hycosim fmu: error: `scenario` 'no-such-scenario' is neither")
    from studies.controller_fmu import controller_config

    with pytest.raises(ParameterError, match="`mode` must be one of"):
        controller_config(load_scenario("paper-nominal"), "pid")
