"""The attitude controller of a scenario exported as an FMU (studies.controller_fmu,
hycosim fmu export-controller), for every registered kind that can run as the attitude
loop: fmpy validate, and the round trip: our quadrotor FMU and the controller FMU wired
in an .ssp, run through read_ssp, against the Python attitude loop of one agent on the
same plant FMU, with the registry's mode codes on the FMU's ``mode`` output."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import Constant, Diagram, Master, ParameterError
from hycosim.components.control.blocks import DisturbanceEstimator, MPCController, TubeController
from hycosim.components.control.feedback import SaturatedFeedback
from hycosim.components.control.tube import lqr_gain
from hycosim.components.fmi import FMUBlock, read_ssp, write_ssp
from hycosim.components.quadrotor.attitude import (
    AttitudeError,
    attitude_error_model,
    attitude_switch,
)
from hycosim.components.quadrotor.mixer import Mixer
from hycosim.components.quadrotor.plant import QuadrotorParams, torque_bounds
from hycosim.studies.builder import attitude_controller, controllers
from hycosim.studies.cli import main
from hycosim.studies.controller_fmu import (
    attitude_loop,
    controller_config,
    loop_outputs,
    modes,
    set_loop_inputs,
)
from hycosim.studies.controllers import architecture
from hycosim.studies.metrics import ATTITUDE_ERROR_LIMIT_RAD
from hycosim.studies.scenario import load_scenario

pytest.importorskip("pythonfmu")

STATES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "dphi", "dtheta", "dpsi")
TILT = {"phi0": 0.03, "theta0": -0.02, "psi0": 0.05, "z0": 2.0}  # rad; the loop must level it
DURATION = 3.0  # s: MPC, the switch to TUBE after the 0.5 s dwell, and back


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("ctrl_fmus")


@pytest.fixture(scope="module")
def plant_fmu(quadrotor_fmus):
    return quadrotor_fmus[2]


def test_every_attitude_loop_kind_is_exported():
    """The kinds this file exports: every registered one that reads the error under the
    consensus law (not the PIDs, which read the attitude or run their own outer loop)."""
    assert modes() == ("mpc", "tube", "hybrid", "pd", "lqr", "nmpc")


@pytest.fixture(scope="module", params=modes())
def ctrl_fmu(out, request):
    mode = request.param
    assert main(["fmu", "export-controller", "paper-nominal", "--mode", mode,
                 "--out", str(out)]) == 0
    return mode, out / f"hycosim_attitude_paper-nominal_{mode}.fmu"


def _controller(mode: str, sc, P: QuadrotorParams):
    """The Python loop's controller, built from its design here (the registry's factory
    only for a kind added later, which this file then covers too)."""
    c, dt = sc.controller.hybrid, sc.dt
    mpc, tube, _, _ = controllers(sc, P)
    tau, du = torque_bounds(P), np.array(sc.controller.du_max)
    if mode == "mpc":
        return MPCController("ctrl", mpc, period=dt)
    if mode == "tube":
        return TubeController("ctrl", tube, period=dt)
    if mode == "hybrid":
        return attitude_switch("ctrl", mpc, tube, dt, eps=c.eps, hysteresis=c.hysteresis,
                               dwell=c.dwell)
    if mode == "pd":  # u = -(I omega^2 e + 2 zeta omega I e'), clipped onto both bounds
        s, inertia = sc.controller.pd, P.inertia
        K = -np.hstack([np.diag(inertia * s.omega ** 2), np.diag(2 * s.zeta * s.omega * inertia)])
        return SaturatedFeedback("ctrl", K, -tau, tau, -du, du, period=dt)
    if mode == "lqr":
        s = sc.controller.lqr
        A, B = attitude_error_model(P.inertia, dt)
        K = lqr_gain(A, B, np.diag([s.q_angle] * 3 + [s.q_rate] * 3), s.r * np.eye(3))
        return SaturatedFeedback("ctrl", K, -tau, tau, -du, du, period=dt)
    return attitude_controller("ctrl", load_scenario(sc.name, {"controller.kind": mode}), P, None)


def _python_loop(plant_fmu, mode: str) -> Master:
    sc = load_scenario("paper-nominal")
    P, dt = QuadrotorParams(), sc.dt
    d = Diagram()
    d.add(FMUBlock("plant", plant_fmu, inputs={"thrusts": ["T1", "T2", "T3", "T4"]},
                   outputs={"state": list(STATES)}, parameters=TILT))
    d.add(Constant("ref", np.zeros(3)))
    d.add(Constant("f_t", [P.m * P.g]))
    d.add(AttitudeError("err", dt))
    d.add(_controller(mode, sc, P))
    d.add(Mixer("mixer", P))
    for src, dst in (("plant.state", "err.state"), ("ref.out", "err.attitude_ref"),
                     ("err.xi", "ctrl.x"), ("f_t.out", "mixer.f_t"), ("ctrl.u", "mixer.torque"),
                     ("mixer.thrusts", "plant.thrusts")):
        d.connect(src, dst)
    return Master(d, dt)


def test_exported_controller_passes_fmpy_validate(ctrl_fmu):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    mode, path = ctrl_fmu
    assert validate_fmu(str(path)) == []
    assert FMUBlock("c", path).feedthrough  # outputs from this sample's inputs
    # the mode output says what its codes are: the registry's
    kinds = ("mpc", "tube") if mode == "hybrid" else (mode,)
    var = {v.name: v for v in read_model_description(str(path)).modelVariables}["mode"]
    assert var.description == "the controller acting: " + ", ".join(
        f"{architecture(k).mode_code} {k}" for k in kinds)


def test_round_trip_two_fmus_in_an_ssp_match_the_python_attitude_loop(plant_fmu, ctrl_fmu,
                                                                      tmp_path):
    mode, ctrl_fmu = ctrl_fmu
    d = Diagram()
    d.add(FMUBlock("plant", plant_fmu, inputs={f"T{i}": f"T{i}" for i in range(1, 5)},
                   parameters=TILT))
    d.add(FMUBlock("ctrl", ctrl_fmu, inputs={s: s for s in STATES}))
    for s in STATES:
        d.connect(f"plant.{s}", f"ctrl.{s}")
    for i in range(1, 5):
        d.connect(f"ctrl.T{i}", f"plant.T{i}")
    system = read_ssp(write_ssp(d, tmp_path / "loop.ssp"))
    assert sorted(system.blocks) == ["ctrl", "plant"]  # both FMUs, no Python block
    got = Master(system, 0.01).run(DURATION)
    want = _python_loop(plant_fmu, mode).run(DURATION)
    # the FMU steps the same blocks with the master's own passes: equal here (0.0); the
    # bound leaves room for a BLAS that rounds differently across calls
    X = np.column_stack([got[f"plant.{s}"][:, 0] for s in STATES])
    np.testing.assert_allclose(X, want["plant.state"], rtol=0, atol=1e-12)
    U = np.column_stack([got[f"ctrl.tau{i}"][:, 0] for i in (1, 2, 3)])
    np.testing.assert_allclose(U, want["ctrl.u"], rtol=0, atol=1e-12)
    if mode == "hybrid":  # the code of the controller acting: MPC's, then TUBE's and back
        codes = np.array([architecture("mpc").mode_code, architecture("tube").mode_code])
        np.testing.assert_array_equal(got["ctrl.mode"].ravel(), codes[want.modes["ctrl"].ravel()])
        assert 0 < want.modes["ctrl"].sum() < len(want.t)  # both modes were used
    else:
        assert set(got["ctrl.mode"].ravel()) == {architecture(mode).mode_code}
    att = np.abs(X[:, 6:9])
    assert att.max() < ATTITUDE_ERROR_LIMIT_RAD and att[-1].max() < 1e-6


def _inputs(state) -> dict:
    P = QuadrotorParams()
    return {**dict(zip(STATES, map(float, state), strict=True)), "phi_ref": 0.0, "theta_ref": 0.0,
            "psi_ref": 0.0, "f_t": P.m * P.g}


def _loop(config: dict):
    loop = attitude_loop(config)
    loop.initialize(0.0)
    return loop


def _read(loop, t: float, inputs: dict, mode: str = "hybrid") -> dict:
    """What the FMU's getters return at ``t`` for ``inputs`` (its _read)."""
    set_loop_inputs(loop, inputs)
    loop.output(t)
    return loop_outputs(loop, mode)


def _step(loop, t: float, h: float, inputs: dict) -> None:
    set_loop_inputs(loop, inputs)
    loop.do_step(t, h)


def test_new_inputs_at_the_same_time_replace_the_sample():
    """An importer may set the inputs twice at one time (iteration): the second set
    must give what a fresh loop gives for it, not advance the controller twice (the
    first read moved u_prev, which bounds the next torque's rate)."""
    config = controller_config(load_scenario("paper-nominal"), "hybrid")
    a, b = _loop(config), _loop(config)
    s1, s2 = np.zeros(12), np.zeros(12)
    s1[6], s2[6] = 0.02, -0.01
    first = dict(_read(a, 0.0, _inputs(s1)))

    def close(u, v):  # the QP solver's warm start is not rolled back: a few ulps
        return all(abs(u[k] - v[k]) < 1e-12 for k in u)

    assert not close(first, _read(b, 0.0, _inputs(s2)))  # the inputs matter
    assert close(_read(a, 0.0, _inputs(s2)), _read(b, 0.0, _inputs(s2)))
    _step(a, 0.0, 0.01, _inputs(s2))
    _step(b, 0.0, 0.01, _inputs(s2))
    assert close(_read(a, 0.01, _inputs(s1)), _read(b, 0.01, _inputs(s1)))
    with pytest.raises(ParameterError, match=r"`h` must be a whole multiple of its step 0.01"):
        _step(a, 0.01, 0.005, _inputs(s1))


def test_offset_free_design_matches_the_python_blocks():
    """With controller.offset_free the loop holds the disturbance estimator too."""
    sc = load_scenario("paper-nominal", {"controller.offset_free": True,
                                         "controller.kind": "mpc"})
    P, dt = QuadrotorParams(), sc.dt
    loop = _loop(controller_config(sc, "mpc"))
    assert "dist" in loop.diagram.blocks
    mpc, _, _, _ = controllers(sc, P)
    A, B = attitude_error_model(P.inertia, dt)
    ctrl, est = MPCController("c", mpc, period=dt), DisturbanceEstimator(
        "e", A, B, gain=sc.controller.estimator_gain, period=dt)
    for blk in (ctrl, est):
        blk.initialize(0.0)
    rng = np.random.default_rng(3)
    for k in range(20):
        state = np.zeros(12)
        state[6:9], state[9:] = rng.normal(0, 0.02, 3), rng.normal(0, 0.05, 3)
        got = _read(loop, k * dt, _inputs(state), "mpc")
        assert got["mode"] == architecture("mpc").mode_code
        est.u["x"] = ctrl.u["x"] = state[[6, 7, 8, 9, 10, 11]]
        est.output(k * dt)
        ctrl.u["d"] = est.y["d"]
        ctrl.output(k * dt)
        np.testing.assert_allclose([got[f"tau{i}"] for i in (1, 2, 3)], ctrl.y["u"],
                                   rtol=0, atol=1e-12)
        _step(loop, k * dt, dt, _inputs(state))
        est.u["u"] = ctrl.y["u"]
        for blk in (est, ctrl):
            blk.do_step(k * dt, dt)


def test_export_controller_errors(tmp_path, capsys):
    assert main(["fmu", "export-controller", "no-such-scenario", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.splitlines()[0].startswith(
        "hycosim fmu: error: `scenario` 'no-such-scenario' is neither")
    for kind in ("pid", "pid-attitude"):  # they read the attitude, not the error
        with pytest.raises(ParameterError, match=r"`mode` must be one of \('mpc', 'tube', "
                                                 rf"'hybrid', 'pd', 'lqr', 'nmpc'\); got "
                                                 rf"'{kind}'"):
            controller_config(load_scenario("paper-nominal"), kind)


def test_the_fmu_recomputes_when_an_importer_sets_new_inputs_at_one_time(ctrl_fmu, tmp_path):
    """Through fmpy, as an iterating importer does it: set, get, set other inputs, get;
    the outputs equal a second instance's that only saw the last inputs."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    mode, path = ctrl_fmu
    md = read_model_description(str(path))
    assert md.defaultExperiment.stepSize == "0.01"
    refs = {v.name: v.valueReference for v in md.modelVariables}
    names = [f"T{i}" for i in range(1, 5)] + ["tau1", "tau2", "tau3"]
    unzipped = extract(str(path), unzipdir=tmp_path / "x")
    fmus = [FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=f"c{i}")
            for i in range(2)]
    for f in fmus:
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
    tilted, level = np.zeros(12), np.zeros(12)
    tilted[6], level[7] = 0.2, -0.01
    try:
        for k in range(3):
            a, b = fmus
            a.setReal([refs[s] for s in STATES], list(tilted))
            wrong = a.getReal([refs[n] for n in names])
            a.setReal([refs[s] for s in STATES], list(level))
            b.setReal([refs[s] for s in STATES], list(level))
            got, want = a.getReal([refs[n] for n in names]), b.getReal([refs[n] for n in names])
            assert not np.allclose(wrong, want)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
            assert a.getInteger([refs["mode"]]) == b.getInteger([refs["mode"]])
            for f in fmus:
                f.doStep(currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
    finally:
        for f in fmus:
            f.terminate()
            f.freeInstance()


def test_export_without_out_writes_into_the_working_folder(tmp_path, monkeypatch):
    """No ``out``: the FMU lands in the working folder, and nothing is written into the
    package (its ``fmus/build`` is as it was)."""
    import hycosim.fmus.build
    from hycosim.studies.controller_fmu import export_controller_fmu

    def listing():
        d = hycosim.fmus.build.BUILD_DIR
        return sorted((p.name, p.stat().st_mtime_ns) for p in d.iterdir()) if d.exists() \
            else None
    before = listing()
    monkeypatch.chdir(tmp_path)
    path = export_controller_fmu("paper-nominal", "mpc")
    assert path == tmp_path / "hycosim_attitude_paper-nominal_mpc.fmu"
    assert path.is_file() and path.stat().st_size > 0
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no part file left over
    assert listing() == before
