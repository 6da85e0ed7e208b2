"""The controller registry (studies.controllers, D30): a scratch architecture registered in
a test is in the scenario check, the CLI, the builder and the study plan with no other
edit; designs are cached by their settings; the search spaces lie inside the schema; old
flat ``[controller]`` keys still load, with a warning naming where they moved."""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies import controllers as C
from hycosim.studies.controllers import Architecture, Knob
from hycosim.studies.scenario import defaults, load_scenario, scenario_keys
from hycosim.studies.schema import key, positive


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
                                               log=True),)))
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
                                             r"'lqr'\); got 'scratch'"):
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


def test_the_plan_holds_every_registered_kind_and_no_other_name():
    from hycosim.studies.paper import plan

    assert [a.key for a in plan.ARCHS if a.key in C.kinds()] == list(C.kinds())
    assert set(plan.GRIDS) <= set(C.kinds())
    assert set(plan.FIXED) | set(plan.SWITCHED) == {a.key for a in plan.ARCHS}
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


@pytest.mark.parametrize("kind", ["mpc", "tube", "hybrid", "pd", "pid-attitude", "pid", "lqr"])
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
