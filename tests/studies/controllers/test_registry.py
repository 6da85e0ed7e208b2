"""The controller registry (studies.controllers, D30): a scratch architecture registered in
a test is in the scenario check, the CLI, the builder, the study plan and the controller
FMU export with no other edit, and so is the one CONTRIBUTING.md's recipe adds; designs
are cached by their settings; the search spaces lie inside the schema; old flat
``[controller]`` keys still load, with a warning naming where they moved."""

from __future__ import annotations

import importlib.util
import json
import re
import sys
import warnings
from dataclasses import dataclass

import numpy as np
import pytest
from hycosim.automaton.exceptions import HycosimError, ParameterError
from hycosim.studies import controllers as C
from hycosim.studies.controllers import Architecture, Knob
from hycosim.studies.scenario import defaults, load_scenario, scenario_keys
from hycosim.studies.schema import key, positive

from tests.helpers import ROOT


@dataclass(frozen=True)
class ScratchSettings:
    """``[controller.scratch]``: a proportional-derivative law of one gain."""

    omega: float = key(12.0, positive, doc="the closed loop's natural frequency",
                       unit="rad/s")


def _scratch(ctx: C.Context, name: str, instances: int | None):
    from hycosim.components.control.feedback import SaturatedFeedback

    s = ctx.settings("scratch")
    inertia = ctx.params.inertia
    K = -np.hstack([np.diag(inertia * s.omega ** 2), np.diag(2.0 * s.omega * inertia)])
    tau, du = ctx.model.bounds()
    return SaturatedFeedback(name, K, -tau, tau, -du, du, instances=instances,
                             period=ctx.sc.dt)


@pytest.fixture
def scratch():
    arch = C.register(Architecture("scratch", ScratchSettings, _scratch, label="scratch PD",
                                   doc="a test's PD", style=("C6", "d"),
                                   space=(Knob("controller.scratch.omega", 4.0, 40.0,
                                               log=True),), mode_code=9))
    yield arch
    C.unregister("scratch")


def test_a_registered_architecture_is_in_the_scenario_check(scratch):
    assert "controller.scratch.omega" in [k for k, *_ in scenario_keys()]
    assert defaults()["controller"]["scratch"] == {"omega": 12.0}
    sc = load_scenario("paper-noise", {"controller.kind": "scratch",
                                       "controller.scratch.omega": 20.0})
    assert sc.controller.settings == ScratchSettings(20.0) == sc.controller.scratch
    with pytest.raises(ParameterError, match=r"`controller.scratch.omega` must be > 0; got "
                                             r"-1.0"):
        load_scenario("paper-noise", {"controller.scratch.omega": -1.0})


def test_an_unregistered_kind_is_refused_with_the_registered_ones():
    with pytest.raises(ParameterError, match=r"`controller.kind` must be one of \('mpc', "
                                             r"'tube', 'hybrid', 'pd', 'pid-attitude', 'pid', "
                                             r"'lqr', 'nmpc'\); got 'scratch'"):
        load_scenario("paper-noise", {"controller.kind": "scratch"})
    with pytest.raises(ParameterError, match=r"unknown scenario key `controller.scratch`"):
        load_scenario("paper-noise", {"controller.scratch.omega": 1.0})


def test_a_registered_architecture_is_a_cli_choice_and_runs(scratch, tmp_path, capsys):
    from hycosim.studies.cli import main

    with pytest.raises(SystemExit):
        main(["run", "--help"])
    assert "scratch" in capsys.readouterr().out
    out = tmp_path / "run"
    assert main(["run", "paper-noise", "--controller", "scratch", "--duration", "0.3",
                 "--no-figures", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == "scratch" and summary["status"] == "ok"


def test_a_registered_architecture_is_built_in_both_layouts(scratch):
    from hycosim.components.control.feedback import SaturatedFeedback
    from hycosim.studies.simulation import simulate_scenario

    sc = load_scenario("paper-noise", {"controller.kind": "scratch", "duration": 0.5})
    fleet, _, info = simulate_scenario(sc, layout="fleet")
    agents, _, _ = simulate_scenario(sc, layout="agents")
    assert isinstance(info.controllers[0], SaturatedFeedback) and info.controller == "scratch"
    assert info.tube is None
    np.testing.assert_allclose(fleet["state"], agents["state"], rtol=0, atol=1e-9)


def test_a_registered_architecture_is_in_the_study_plan(scratch):
    from hycosim.studies.paper import plan

    a = plan.arch("scratch")
    assert (a.label, a.kind, a.points, a.style, a.switched) == \
        ("scratch PD", "scratch", [{}], ("C6", "d"), False)
    assert "scratch" in plan.FIXED and "scratch" in [x.key for x in plan.ARCHS]
    assert ("scratch", 0, {}) in [(x.key, i, p) for x, i, p in plan.grid(quick=True)]
    assert C.space("scratch") == (Knob("controller.scratch.omega", 4.0, 40.0, log=True),)


def _level_inputs(phi: float) -> dict:
    from hycosim.components.quadrotor.plant import QuadrotorParams
    from hycosim.studies.controller_fmu import INPUTS

    P = QuadrotorParams()
    return {**dict.fromkeys(INPUTS, 0.0), "phi": phi, "f_t": P.m * P.g}


def test_a_registered_architecture_exports_as_the_controller_fmu(scratch, tmp_path, capsys):
    from hycosim.components.control.feedback import SaturatedFeedback
    from hycosim.components.quadrotor.plant import QuadrotorParams, torque_bounds
    from hycosim.studies.cli import main
    from hycosim.studies.controller_fmu import (
        attitude_loop,
        controller_config,
        loop_outputs,
        modes,
        set_loop_inputs,
    )

    assert modes() == C.attitude_kinds() == ("mpc", "tube", "hybrid", "pd", "lqr", "nmpc",
                                             "scratch")
    with pytest.raises(SystemExit):
        main(["fmu", "export-controller", "--help"])
    assert "scratch" in capsys.readouterr().out
    sc = load_scenario("paper-nominal")
    loop = attitude_loop(controller_config(sc, "scratch"))
    assert isinstance(loop.diagram.blocks["ctrl"], SaturatedFeedback)
    loop.initialize(0.0)
    set_loop_inputs(loop, _level_inputs(0.02))
    loop.output(0.0)
    got = loop_outputs(loop, "scratch")
    # its law on xi = (0.02, 0, 0, 0, 0, 0) from rest, clipped onto both bounds
    P = QuadrotorParams()
    tau, du = torque_bounds(P), np.array(sc.controller.du_max)
    want = np.clip(-P.inertia[0] * 12.0 ** 2 * 0.02, max(-tau[0], -du[0]), min(tau[0], du[0]))
    assert got["mode"] == 9 and got["tau1"] == pytest.approx(want, rel=1e-12)
    assert got["tau2"] == got["tau3"] == 0.0
    pytest.importorskip("pythonfmu")
    fmpy = pytest.importorskip("fmpy")
    assert main(["fmu", "export-controller", "paper-nominal", "--mode", "scratch",
                 "--out", str(tmp_path)]) == 0
    md = fmpy.read_model_description(str(tmp_path / "hycosim_attitude_paper-nominal_scratch.fmu"))
    assert md.description == "hycosim attitude controller (scratch)"
    assert {v.name: v for v in md.modelVariables}["mode"].description == \
        "the controller acting: 9 scratch"


def _switch(ctx: C.Context, name: str, instances: int | None):
    """A switch from the scratch law to the PD past 0.01 rad (modes named by the kinds)."""
    from hycosim.automaton.family import InfNormGuard
    from hycosim.automaton.hybrid import Edge
    from hycosim.components.control.blocks import SwitchingController
    from hycosim.studies.builder import attitude_controller

    modes = {"SCRATCH": _scratch(ctx, f"{name}_s", instances),
             "PD": attitude_controller(f"{name}_pd", load_scenario(
                 "paper-nominal", {"controller.kind": "pd"}), ctx.params, instances)}
    if ctx.settings("scratch").omega == 13.0:  # a switch whose mode names no kind
        modes["OTHER"] = modes.pop("PD")
    first, second = modes
    return SwitchingController(name, modes, [Edge(first, second, InfNormGuard("x", (0, 3), 0.01),
                                                  +1)], first)


def test_a_switched_architecture_reports_its_active_controllers_code(scratch):
    """The hybrid's rule for any switch: the ``mode`` output is the code of the kind its
    active mode is named for."""
    from hycosim.studies.controller_fmu import (
        attitude_loop,
        controller_config,
        loop_outputs,
        set_loop_inputs,
    )

    C.register(Architecture("scratch-switch", ScratchSettings, _switch, "scratch switch", "x",
                            ("k", "o"), uses=("scratch", "pd"), switched=True))
    try:
        loop = attitude_loop(controller_config(load_scenario("paper-nominal"), "scratch-switch"))
        loop.initialize(0.0)
        seen = []
        for k, phi in enumerate((0.001, 0.005, 0.05)):
            set_loop_inputs(loop, _level_inputs(phi))
            loop.output(k * 0.01)
            seen.append(loop_outputs(loop, "scratch-switch")["mode"])
            loop.do_step(k * 0.01, 0.01)
        assert seen == [9, 9, C.architecture("pd").mode_code]
        sc = load_scenario("paper-nominal", {"controller.scratch.omega": 13.0})
        with pytest.raises(HycosimError, match=r"controller kind 'scratch-switch': its modes "
                                               r"\['OTHER'\] name none of the kinds it uses"):
            attitude_loop(controller_config(sc, "scratch-switch"))
    finally:
        C.unregister("scratch-switch")


def test_mode_codes_are_unique_and_kept_for_the_attitude_loop():
    codes = {a.kind: a.mode_code for a in C.registered()}
    assert codes == {"mpc": 0, "tube": 1, "hybrid": None, "pd": 2, "pid-attitude": None,
                     "pid": None, "lqr": 3, "nmpc": 5}
    assert C.attitude_kinds() == tuple(a.kind for a in C.registered()
                                       if a.feedback == "error" and a.outer == "consensus")


def test_the_plan_holds_every_registered_kind_and_no_other_name():
    from hycosim.studies.paper import plan

    assert [a.key for a in plan.ARCHS if a.key in C.kinds()] == list(C.kinds())
    assert set(plan.GRIDS) <= set(C.kinds())
    assert set(plan.FIXED) | set(plan.SWITCHED) | {"nmpc"} == {a.key for a in plan.ARCHS}
    for a in plan.ARCHS:  # every grid point is a valid scenario
        for p in a.points:
            load_scenario("paper-noise", {"controller.kind": a.kind, **p})


def test_designs_are_cached_by_every_setting():
    """A setting a design reads is in its cache key by construction (the old hand-kept
    tuple could miss one and silently reuse a stale design)."""
    from hycosim.components.quadrotor.plant import QuadrotorParams
    from hycosim.studies.builder import controllers

    p = QuadrotorParams()
    base = controllers(load_scenario("paper-noise"), p)
    assert controllers(load_scenario("paper-noise"), p)[0] is base[0]
    for over, changed in (({"controller.mpc.solver": "quadprog"}, 0),
                          ({"controller.mpc.q_rate": 11.0}, 0),
                          ({"controller.tube.lqr_r": 0.06}, 1),
                          ({"controller.offset_free": True}, 0),
                          ({"disturbance.tube_noise_bound": [2.0, 2.0, 0.3]}, 1)):
        new = controllers(load_scenario("paper-noise", over), p)
        assert new[changed] is not base[changed], over
    tube_only = controllers(load_scenario("paper-noise", {"controller.tube.lqr_r": 0.06}), p)
    assert tube_only[0] is base[0]  # the MPC does not read the tube's table


def test_the_lqr_and_the_matched_pid_use_the_tubes_gain_without_the_tube():
    from hycosim.components.quadrotor.plant import QuadrotorParams
    from hycosim.studies.builder import controllers
    from hycosim.studies.controllers.lqr import lqr_design

    sc = load_scenario("paper-noise")
    tube = controllers(sc, QuadrotorParams())[1]
    K = C.design(lqr_design, sc.controller.lqr, C.Model.of(sc, QuadrotorParams()))
    assert np.array_equal(K, tube.K)


@pytest.mark.parametrize("kind", ["mpc", "tube", "hybrid", "pd", "pid-attitude", "pid", "lqr",
                                  "nmpc"])
def test_every_search_space_lies_inside_the_schema(kind):
    space = C.space(kind)
    assert space and len({k.key for k in space}) == len(space)
    for end in ("low", "high"):
        over = {k.key: (int(getattr(k, end)) if k.integer else float(getattr(k, end)))
                for k in space}
        load_scenario("paper-noise", {"controller.kind": kind, **over})
    keys = {k for k, *_ in scenario_keys()}
    assert {k.key for k in space} <= keys


def test_the_hybrids_space_is_both_controllers_and_its_guard_jointly():
    keys = [k.key for k in C.space("hybrid")]
    assert keys[:len(C.space("mpc"))] == [k.key for k in C.space("mpc")]
    assert {"controller.tube.lqr_q_angle", "controller.hybrid.eps",
            "controller.hybrid.hysteresis", "controller.hybrid.dwell"} <= set(keys)
    assert not any(k.endswith("r_rate") or k.endswith("lqr_r") for k in keys)


def test_old_flat_keys_load_with_a_warning_naming_their_tables(tmp_path):
    new = load_scenario("paper-noise", {"controller.mpc.q_angle": 500.0,
                                        "controller.tube.q_angle": 500.0,
                                        "controller.pid-attitude.omega": 9.0,
                                        "controller.pid.omega": 9.0})
    with pytest.warns(FutureWarning, match=r"`controller.q_angle` moved to "
                                           r"`controller.mpc.q_angle` and "
                                           r"`controller.tube.q_angle`"):
        old = load_scenario("paper-noise", {"controller.q_angle": 500.0})
    f = tmp_path / "old.toml"
    f.write_text('[controller]\nkind = "pid"\npid_omega = 9.0\n')
    with pytest.warns(FutureWarning, match=r"`controller.pid_omega` moved to "
                                           r"`controller.pid-attitude.omega` and "
                                           r"`controller.pid.omega`"):
        from_file = load_scenario(f)
    assert old.controller.mpc == new.controller.mpc and old.controller.tube == new.controller.tube
    assert from_file.controller.pid == new.controller.pid and from_file.controller.kind == "pid"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in ("paper-noise", "paper-bounds", "paper-bursts", "paper-fault",
                     "paper-maneuver", "paper-nominal"):
            load_scenario(name)  # the shipped scenarios use the tables


def test_a_misspelt_controller_key_is_matched_against_the_tables():
    with pytest.raises(ParameterError, match=r"`controller.epsilon` \(did you mean "
                                             r"'hybrid.eps'\?\)"):
        load_scenario("paper-noise", {"controller.epsilon": 1e-3})
    with pytest.raises(ParameterError, match=r"`controller` has no table 'mcp'.*did you mean "
                                             r"'mpc'"):
        load_scenario("paper-noise").controller["mcp"]
    with pytest.raises(AttributeError, match=r"`controller` has no key or table 'mcp'"):
        load_scenario("paper-noise").controller.mcp  # noqa: B018


def test_registration_errors(scratch):
    with pytest.raises(ParameterError, match=r"controller kind 'scratch' is already registered"):
        C.register(scratch)
    with pytest.raises(ParameterError, match=r"`register` takes an Architecture; got 3"):
        C.register(3)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=r"uses the tables of \['nope'\], which are not "
                                             r"registered"):
        C.register(Architecture("x", ScratchSettings, _scratch, "x", "x", ("k", "o"),
                                uses=("nope",)))
    with pytest.raises(ParameterError, match=r"`outer` must be one of \('consensus', "
                                             r"'position-pid'\); got 'none'"):
        Architecture("x", ScratchSettings, _scratch, "x", "x", ("k", "o"), outer="none")
    with pytest.raises(ParameterError, match=r"`feedback` must be one of"):
        Architecture("x", ScratchSettings, _scratch, "x", "x", ("k", "o"), feedback="y")
    with pytest.raises(ParameterError, match=r"`settings` must be a dataclass; got 1"):
        Architecture("x", 1, _scratch, "x", "x", ("k", "o"))  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=r"`legacy` names fields its settings lack: "
                                             r"\['gain'\]"):
        Architecture("x", ScratchSettings, _scratch, "x", "x", ("k", "o"),
                     legacy={"old": "gain"})
    with pytest.raises(ParameterError, match=r"architecture 'x' reads the error `xi` under "
                                             r"the consensus law, so it exports as the "
                                             r"attitude controller FMU: it needs a `mode_code` "
                                             r"\(the FMU's `mode` output; taken: \{'mpc': 0, "
                                             r"'tube': 1, 'pd': 2, 'lqr': 3, 'nmpc': 5, "
                                             r"'scratch': 9\}\); got None"):
        C.register(Architecture("x", ScratchSettings, _scratch, "x", "x", ("k", "o")))
    with pytest.raises(ParameterError, match=r"architecture 'x': `mode_code` 2 is 'pd''s"):
        C.register(Architecture("x", ScratchSettings, _scratch, "x", "x", ("k", "o"),
                                mode_code=2))
    for bad in (-1, True, 1.0, "3"):
        with pytest.raises(ParameterError, match=r"architecture 'x': `mode_code` must be a "
                                                 rf"non-negative int or None; got {bad!r}"):
            Architecture("x", ScratchSettings, _scratch, "x", "x", ("k", "o"),
                         mode_code=bad)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=r"architecture 'x' switches: it reports the code "
                                             r"of its active mode's controller, so `mode_code` "
                                             r"must be None; got 4"):
        Architecture("x", ScratchSettings, _scratch, "x", "x", ("k", "o"), switched=True,
                     mode_code=4)
    # one that reads the attitude is no attitude loop: it needs no code
    C.register(Architecture("x", ScratchSettings, _scratch, "x", "x", ("k", "o"),
                            feedback="attitude"))
    try:
        assert "x" in C.kinds() and "x" not in C.attitude_kinds()
    finally:
        C.unregister("x")
    with pytest.raises(ParameterError, match=r"controller kind 'nope' is not registered"):
        C.unregister("nope")
    with pytest.raises(ParameterError, match=r"controller kind 'tube' is used by \['hybrid', "
                                             r"'pid-attitude', 'pid'\]"):
        C.unregister("tube")
    with pytest.raises(ParameterError, match=r"`controller.kind` must be one of .*got 'hybird'"
                                             r" \(did you mean 'hybrid'\?\)"):
        C.architecture("hybird")
    with pytest.raises(ParameterError, match=r"knob `k` needs low <= high \(and low > 0 on a "
                                             r"log scale\); got low=0.0, high=1.0"):
        Knob("k", 0.0, 1.0, log=True)


def _recipe() -> tuple[str, str]:
    """The new module and the ``BUILTIN`` line of CONTRIBUTING.md's "adding a controller
    architecture" diff."""
    text = (ROOT / "CONTRIBUTING.md").read_text(encoding="utf-8")
    diff = re.search(r"```diff\n--- /dev/null\n\+\+\+ b/studies/controllers/(\w+)\.py\n(.*?)```",
                     text, re.S)
    assert diff, "CONTRIBUTING.md lost its diff of adding a controller"
    module, body = diff.group(1), diff.group(2)
    new_file, _, init = body.partition("--- a/studies/controllers/__init__.py")
    source = "\n".join(line[1:] for line in new_file.splitlines() if line.startswith("+"))
    added = [line[1:] for line in init.splitlines() if line.startswith("+BUILTIN")]
    assert len(added) == 1 and added[0].rstrip(")").endswith(f'"{module}"'), added
    return module, source


def test_the_contributing_recipe_adds_an_architecture_seen_everywhere(tmp_path):
    """CONTRIBUTING.md's whole diff of adding one (its new module, imported as the package's
    own) gives a kind the scenario check, the builder, the plan and the FMU export see."""
    from hycosim.studies.controller_fmu import attitude_loop, controller_config, modes
    from hycosim.studies.paper import plan

    module, source = _recipe()
    path = tmp_path / f"{module}.py"
    path.write_text(source + "\n", encoding="utf-8")
    name = f"hycosim.studies.controllers.{module}"
    before = C.kinds()
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    try:
        spec.loader.exec_module(mod)
        (kind,) = [k for k in C.kinds() if k not in before]
        sc = load_scenario("paper-noise", {"controller.kind": kind})
        assert f"controller.{kind}.omega" in [k for k, *_ in scenario_keys()]
        assert kind in modes() and kind in [a.key for a in plan.ARCHS]
        loop = attitude_loop(controller_config(sc, kind))
        assert type(loop.diagram.blocks["ctrl"]).__name__ == "SaturatedFeedback"
    finally:
        if len(C.kinds()) > len(before):
            C.unregister(C.kinds()[-1])
        sys.modules.pop(name, None)
