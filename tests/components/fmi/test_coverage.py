"""FMI coverage with our own test FMUs (fmus/models.py, built from C for FMI 2.0
and 3.0): every variable type as input, output and parameter, arrays and
structural parameters, feedthrough and algebraic loops, termination, error
status and per-instance logs, misuse after close or error, rollback memory,
model exchange with state events, and event location on FMU outputs."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import (
    AlgebraicLoopError,
    Diagram,
    FMUError,
    Master,
    ParameterError,
    SimulationError,
    simulate,
)
from hycosim.automaton.blocks import Table
from hycosim.automaton.hybrid import Edge, HybridAutomaton, Mode
from hycosim.components.fmi.block import FMUBlock
from hycosim.components.fmi.me import FMUModelExchangeBlock
from hycosim.fmus.models import FMI2_TYPES, FMI3_TYPES


@pytest.fixture(scope="session")
def fmu(fmu_model):
    return fmu_model  # built once per session, shared with the other files


# Extreme values of each type: both ends of the integer ranges, values that need every bit.
EXTREMES = {
    "Float64": [np.pi, -1e300, 5e-324],
    "Float32": [float(np.float32(np.pi)), float(np.float32(-3.4e38))],
    "Int8": [-128, 127], "UInt8": [0, 255], "Int16": [-32768, 32767], "UInt16": [0, 65535],
    "Int32": [-2 ** 31, 2 ** 31 - 1], "UInt32": [0, 2 ** 32 - 1],
    "Int64": [-2 ** 63, 2 ** 63 - 1], "UInt64": [0, 2 ** 64 - 1], "Boolean": [1, 0],
    "Enumeration": [-1, 5], "String": ["héllo ✓", ""], "Binary": [b"\x00\xffab", b""],
}
MATRIX = [(2, t) for t in FMI2_TYPES] + [(3, t) for t in FMI3_TYPES]
_DTYPE = {"Int64": np.int64, "UInt64": np.uint64}


@pytest.mark.parametrize("fmi,typ", MATRIX)
def test_every_type_round_trips_as_input_output_and_parameter(fmu, fmi, typ):
    path = fmu("types", fmi)
    for val in EXTREMES[typ]:
        b = FMUBlock("t", path, parameters={f"p_{typ}": val})
        b.initialize(0.0)
        if typ in ("String", "Binary"):
            # ports of one str / bytes (object arrays), values, and parameters
            assert b.inputs[f"u_{typ}"] == 1 and f"u_{typ}" not in b.non_signals
            b.set_value(f"u_{typ}", val)
            assert b.get_value(f"y_{typ}") == val
            assert b.get_value(f"q_{typ}") == val
            b.u[f"u_{typ}"] = np.array([val], dtype=object)  # the port sends it each step
            b.do_step(0.0, 0.1)
            assert b.get_value(f"y_{typ}") == val
            b.u[f"u_{typ}"] = np.array([val[::-1]], dtype=object)
            b.output(0.1)
            y = b.y[f"y_{typ}"]
            assert y.dtype == object and y.tolist() == [val[::-1]]
            assert b.y[f"q_{typ}"].tolist() == [val]
        else:
            assert b.feedthrough
            for p in b.inputs:
                if p[2:] not in ("String", "Binary"):  # these keep their start values
                    b.u[p] = np.zeros(b.inputs[p], dtype=_DTYPE.get(p[2:], float))
            b.u[f"u_{typ}"] = np.array([val], dtype=_DTYPE.get(typ, float))
            b.output(0.0)
            y, q = b.y[f"y_{typ}"], b.y[f"q_{typ}"]
            assert y.dtype == _DTYPE.get(typ, float)
            assert int(y[0]) == val if typ in _DTYPE else y[0] == val
            assert int(q[0]) == val if typ in _DTYPE else q[0] == val
            b.do_step(0.0, 0.1)
            b.output(0.1)
            assert b.y[f"y_{typ}"][0] == y[0]
        # tunable: changed during the run
        b.set_value(f"p_{typ}", EXTREMES[typ][0])
        if typ in ("String", "Binary"):
            assert b.get_value(f"q_{typ}") == EXTREMES[typ][0]
        else:
            b.output(0.1)
            assert b.y[f"q_{typ}"][0] == np.array(EXTREMES[typ][0], dtype=_DTYPE.get(typ, float))
        b.close()


def test_fmi2_value_references_shared_across_types_reach_their_own_variables(fmu):
    """In the FMI 2 types FMU, p_Float64, p_Int32, p_Boolean and p_String all have value
    reference 23: each is set and read through its own type's function."""
    b = FMUBlock("t", fmu("types", 2), parameters={"p_Float64": 2.5, "p_Int32": -7,
                                                  "p_Boolean": True, "p_String": "s"})
    assert {b._vars[f"p_{t}"].valueReference for t in ("Float64", "Int32", "Boolean",
                                                      "String")} == {23}
    b.initialize(0.0)
    b.output(0.0)
    assert (b.y["q_Float64"][0], b.y["q_Int32"][0], b.y["q_Boolean"][0]) == (2.5, -7.0, 1.0)
    assert b.get_value("q_String") == "s" and b.get_value("p_Int32") == [-7]
    b.close()


def test_tunable_parameter_from_an_input_port_follows_a_schedule(fmu):
    for fmi in (2, 3):
        b = FMUBlock("t", fmu("types", fmi), inputs={"p": "p_Float64"},
                     outputs={"q": "q_Float64"})
        d = Diagram([Table("sched", [0.0, 0.3], [[1.0], [4.0]], kind="zoh"), b])
        d.connect("sched.out", "t.p")
        tr = simulate(d, 0.1, 0.6)
        assert tr["t.q"][:, 0].tolist() == [1.0, 1.0, 1.0, 4.0, 4.0, 4.0, 4.0]


def test_arrays_structural_parameter_and_element_names(fmu):
    path = fmu("types", 3)
    b = FMUBlock("a", path, parameters={"n": 5, "pa": [7.0, -8.0]},
                 inputs={"ua": "ua", "second": "ia[2]"}, outputs={"ya": "ya", "qa": "qa",
                                                              "j": ["ja[2]", "ja[1]"]})
    assert b.inputs == {"ua": 5, "second": 1} and b.outputs == {"ya": 5, "qa": 2, "j": 2}
    b.initialize(0.0)
    b.u["ua"] = np.arange(5.0) + 0.5
    b.u["second"] = np.array([-9.0])
    b.output(0.0)
    assert b.y["ya"].tolist() == [0.5, 1.5, 2.5, 3.5, 4.5]
    assert b.y["qa"].tolist() == [7.0, -8.0]
    assert b.y["j"].tolist() == [-9.0, 0.0]  # ja[1] keeps the start value of ia[1]
    b.close()
    default = FMUBlock("a", path)
    assert default.inputs["ua"] == 3 and default.outputs["ya"] == 3  # n's start value
    with pytest.raises(ParameterError, match=r"element 'ua\[4\]' is out of range; 'ua' has 3 "
                                             r"element\(s\), addressed ua\[1\] .. ua\[3\]"):
        FMUBlock("a", path, inputs={"x": "ua[4]"})
    with pytest.raises(ParameterError, match=r"'pa' is a Float64 variable of 2 element\(s\); "
                                             r"got 3 value\(s\)"):
        FMUBlock("a", path, parameters={"pa": [1.0, 2.0, 3.0]})


@pytest.mark.parametrize("fmi", [2, 3])
def test_type_errors_are_caught_when_the_block_is_built(fmu, fmi):
    path = fmu("types", fmi)
    i32, f64 = ("an Integer", "a Real") if fmi == 2 else ("an Int32", "a Float64")
    cases = [("p_Int32", 1.5, (rf"'p_Int32' is {i32} variable; got 1.5, expected integers in "
                              r"\[-2147483648, 2147483647\]")),
             ("p_Int32", 2 ** 31, r"got 2147483648, expected integers"),
             ("p_Boolean", "yes", (r"'p_Boolean' is a Boolean variable; got 'yes' \(str\), "
                                  r"expected 0/1 or a bool")),
             ("p_Float64", "1.0", (rf"'p_Float64' is {f64} variable; got '1.0' \(str\), "
                                  r"expected real numbers")),
             ("p_Float64", True, r"got the bool True"),
             ("p_String", 3, r"'p_String' is a String variable; got 3 \(int\), expected a str"),
             ("p_Enumeration", 4, (r"got 4, expected one of the item values \[-1, 0, 5\] "
                                  r"\(low, mid, high\)")),
             ("y_Float64", 1.0, (r"'y_Float64' is an output of the FMU without an exact start "
                                r"value"))]
    if fmi == 3:
        cases += [("p_UInt8", -1, (r"'p_UInt8' is an UInt8 variable; got -1, expected integers "
                                  r"in \[0, 255\]")),
                  ("p_Binary", "ab", r"expected bytes")]
    for name, value, msg in cases:
        with pytest.raises(ParameterError, match=r"`parameters`: .*" + msg):
            FMUBlock("t", path, parameters={name: value})
    b = FMUBlock("t", path, parameters={"p_Enumeration": "high"})  # an item name
    assert b.parameters["p_Enumeration"] == [5]
    with pytest.raises(ParameterError, match=r"port 's' mixes String/Binary variables with "
                                             r"others; a String or Binary port maps one"):
        FMUBlock("t", path, inputs={"s": ["u_String", "u_Float64"]})
    # an input value the type cannot hold is an error naming port, variable and type
    b = FMUBlock("t", path, inputs={"i": "u_Int32", "e": "u_Enumeration"})
    b.initialize(0.0)
    b.u["i"], b.u["e"] = np.array([0.5]), np.array([5.0])
    with pytest.raises(ParameterError, match=r"input port 'i' element 0 goes to u_Int32 "
                                             r"\((Int32|Integer)\) and got 0.5; expected "
                                             r"integers"):
        b.do_step(0.0, 0.1)
    b.u["i"], b.u["e"] = np.array([1.0]), np.array([4.0])
    with pytest.raises(ParameterError, match=r"goes to u_Enumeration \(Enumeration\) and got "
                                             r"4.0; expected one of \[-1, 0, 5\]"):
        b.do_step(0.0, 0.1)
    with pytest.raises(ParameterError, match=r"'y_Float64' is a continuous output; only inputs "
                                             r"and tunable parameters"):
        b.set_value("y_Float64", 1.0)
    b.close()


# -- feedthrough --------------------------------------------------------------------------------
@pytest.mark.parametrize("fmi", [2, 3])
def test_feedthrough_output_at_tk_reflects_the_input_at_tk_and_loops_are_reported(fmu, fmi):
    path = fmu("types", fmi)
    b = FMUBlock("echo", path, inputs={"u": "u_Float64"}, outputs={"y": "y_Float64"})
    assert b.feedthrough
    d = Diagram([b, Table("ramp", [0.0, 1.0], [[0.0], [1.0]])])
    d.connect("ramp.out", "echo.u")
    tr = simulate(d, 0.1, 1.0)
    assert np.array_equal(tr["echo.y"], tr["ramp.out"])  # same t_k, no one-step delay
    # an output that depends on no input: no feedthrough
    p = FMUBlock("p", path, inputs={"u": "u_Float64"}, outputs={"q": "q_Float64"})
    assert not p.feedthrough
    a = FMUBlock("a", path, inputs={"u": "u_Float64"}, outputs={"y": "y_Float64"})
    c = FMUBlock("c", path, inputs={"u": "u_Float64"}, outputs={"y": "y_Float64"})
    loop = Diagram([a, c])
    loop.connect("a.y", "c.u")
    loop.connect("c.y", "a.u")
    with pytest.raises(AlgebraicLoopError, match=r"algebraic loop through the feedthrough "
                                                 r"blocks (a -> c -> a|c -> a -> c)") as err:
        Master(loop, 0.1)
    assert sorted(err.value.cycle) == ["a", "c"]


# -- termination and errors ---------------------------------------------------------------------
@pytest.mark.parametrize("fmi", [2, 3])
def test_an_fmu_that_asks_to_stop_ends_the_run_at_its_time_with_the_trace_kept(fmu, fmi):
    b = FMUBlock("clock", fmu("stopper", fmi), parameters={"stop_time": 0.45})
    tr = simulate(Diagram([b]), 0.1, 2.0)
    end = tr.meta["end"]
    assert end["t"] == 0.45 and end["block"] == "clock"
    assert "asked to terminate at t = 0.45 s" in end["message"]
    assert "stop_time 0.45 reached" in end["reason"]
    # the trace ends at the termination time, with the FMU's outputs there
    assert np.allclose(tr.t, [0.0, 0.1, 0.2, 0.3, 0.4, 0.45]) and \
        tr["clock.x"][:, 0].tolist() == tr.t.tolist()
    assert tr.meta["t_stop"] == 0.45
    with pytest.raises(FMUError, match=r"is terminated at t = 0.45 s \(the FMU asked to stop\)"):
        b.output(0.5)
    full = simulate(Diagram([FMUBlock("clock", fmu("stopper", fmi))]), 0.1, 0.5)
    assert full.meta["end"] == {"reason": "completed", "t": 0.5}


@pytest.mark.parametrize("fmi", [2, 3])
def test_error_status_carries_the_log_of_its_own_instance(fmu, fmi):
    """Two instances of one FMU: the failing one (registered first) gets the message."""
    path = fmu("stopper", fmi)
    bad = FMUBlock("bad", path, parameters={"fail_time": 0.25})
    good = FMUBlock("good", path)
    with pytest.raises(SimulationError, match=r"failed in block 'bad'") as err:
        simulate(Diagram([bad, good]), 0.1, 1.0)
    cause = err.value.__cause__
    assert isinstance(cause, FMUError) and cause.status == "Error"
    assert cause.function == f"fmi{fmi}DoStep"
    assert any("deliberate error at t = 0.25" in m for m in cause.log)
    assert bad.log == cause.log and good.log == []
    assert len(err.value.trace) == 2  # up to, not including, the failing step at t = 0.2


@pytest.mark.parametrize("fmi", [2, 3])
def test_calls_after_close_error_or_before_init_raise_a_clear_error(fmu, fmi):
    b = FMUBlock("c", fmu("stopper", fmi), parameters={"fail_time": 0.05})
    calls = [lambda: b.output(0.0), lambda: b.do_step(0.0, 0.1), lambda: b.get_state(),
             lambda: b.set_state(b"x"), lambda: b.get_value("x"),
             lambda: b.set_value("fail_time", 1.0)]
    for call in calls:
        with pytest.raises(FMUError, match=r"FMU block 'c' \(stopper-fmi\d.fmu\) is not "
                                           r"initialised; call initialize\(\)"):
            call()
    b.initialize(0.0)
    snap = b.get_state()
    with pytest.raises(FMUError, match=r"fmi\dDoStep returned Error"):
        b.do_step(0.0, 0.1)
    for call in calls:
        with pytest.raises(FMUError, match=r"is unusable after an earlier error "
                                           rf"\(fmi{fmi}DoStep returned Error\)"):
            call()
    b.initialize(0.0)  # a new instance works again; the old snapshot is refused cleanly
    b.do_step(0.0, 0.01)
    with pytest.raises(FMUError, match=r"set_state needs a state from get_state\(\); got str"):
        b.set_state("nonsense")
    b.set_state(snap)
    b.close()
    b.close()  # twice is harmless
    for call in calls:
        with pytest.raises(FMUError, match=r"is closed; call initialize\(\)"):
            call()


# -- model exchange -----------------------------------------------------------------------------
def _impacts(n: int, h0=1.0, g=9.81, e=0.7) -> np.ndarray:
    t = [np.sqrt(2 * h0 / g)]
    v = g * t[0]
    for _ in range(n - 1):
        v *= e
        t.append(t[-1] + 2 * v / g)
    return np.array(t)


@pytest.mark.parametrize("fmi", [2, 3])
def test_me_bouncing_ball_impacts_match_the_analytic_times(fmu, fmi):
    b = FMUModelExchangeBlock("ball", fmu("ball", fmi), rtol=1e-10)
    tr = simulate(Diagram([b]), 0.01, 2.6)
    exact = _impacts(11)  # the 11th impact leaves less than v_min = 0.1 m/s: the ball rests
    assert len(b.event_times) == 11 and tr["ball.bounces"][-1, 0] == 11
    # CVODE's root finding plus the state error at rtol = 1e-10: 4e-11 s at the first
    # impact, accumulating to 7e-9 s over eleven
    assert np.max(np.abs(np.array(b.event_times) - exact)) < 1e-8
    assert abs(b.event_times[0] - exact[0]) < 1e-10
    assert tr["ball.h"].min() > -1e-9
    # fixed-step Euler: events at the end of the sub-step that crosses; first order
    errs = []
    for hs in (1e-3, 1e-4):
        e = FMUModelExchangeBlock("ball", fmu("ball", fmi), solver="euler", fixed_step=hs)
        simulate(Diagram([e]), 0.01, 0.5)
        errs.append(abs(e.event_times[0] - exact[0]))
    assert errs[0] < 2e-3 and 5 < errs[0] / errs[1] < 20


@pytest.mark.parametrize("fmi", [2, 3])
def test_me_van_der_pol_matches_an_independent_solver_and_rolls_back(fmu, fmi):
    from scipy.integrate import solve_ivp

    b = FMUModelExchangeBlock("vdp", fmu("vdp", fmi), parameters={"mu": 1.5}, rtol=1e-10)
    assert not b.feedthrough  # the outputs are states
    d = Diagram([b, Table("force", [0.0, 2.5], [[0.0], [1.0]], kind="zoh")])
    d.connect("force.out", "vdp.f")  # a step in the held input at t = 2.5
    tr = simulate(d, 0.05, 5.0)

    def rhs(t, x):
        return [x[1], 1.5 * (1 - x[0] ** 2) * x[1] - x[0] + (t >= 2.5)]
    ref = solve_ivp(rhs, (0, 5), [2.0, 0.0], t_eval=tr.t, rtol=1e-12, atol=1e-12,
                    max_step=1e-3)
    assert np.max(np.abs(tr["vdp.x0"][:, 0] - ref.y[0])) < 1e-6
    b.initialize(0.0)
    b.u["f"] = np.array([0.5])
    b.do_step(0.0, 1.0)
    snap = b.get_state()
    b.do_step(1.0, 0.5)
    b.output(1.5)
    first = b.y["x0"].copy()
    b.set_state(snap)
    b.do_step(1.0, 0.5)
    b.output(1.5)
    assert np.array_equal(first, b.y["x0"])
    b.close()
    with pytest.raises(FMUError, match=r"does not provide model exchange; it provides "
                                       r"co-simulation \(use FMUBlock\)"):
        FMUModelExchangeBlock("t", fmu("types", fmi))
    with pytest.raises(ParameterError, match=r"`solver` must be one of \('cvode', 'euler'\)"):
        FMUModelExchangeBlock("vdp", fmu("vdp", fmi), solver="rk45")


# -- event location on FMU outputs --------------------------------------------------------------
def _watcher(level: float, band: float) -> HybridAutomaton:
    """Starts ABOVE ``level`` (both test signals do)."""
    g = lambda t, x, u: u["s"][0] - level  # noqa: E731
    return HybridAutomaton("watch", [Mode("BELOW"), Mode("ABOVE")],
                           [Edge("BELOW", "ABOVE", g, +1, hysteresis=band, name="up"),
                            Edge("ABOVE", "BELOW", g, -1, hysteresis=band, name="down")],
                           "ABOVE", semantics="located",
                           inputs={"s": 1}, feedthrough=True)


@pytest.mark.parametrize("model,signal,level,t_stop", [("ball", "h", 0.2, 2.5),
                                                       ("vdp", "x0", 0.0, 10.0)])
@pytest.mark.parametrize("fmi", [2, 3])
def test_event_location_on_a_whole_step_fmu_output_has_no_zeno(fmu, fmi, model, signal, level,
                                                               t_stop):
    """The FMUs advance in whole Euler steps of 1 ms: a guard on their output jumps across
    the threshold. Located with a band of 1e-6, every crossing is found once, at the
    internal step where the FMU's value crosses."""
    path = fmu(model, fmi)
    d = Diagram([FMUBlock("p", path, inputs={}, outputs={"s": signal}), _watcher(level, 1e-6)])
    d.connect("p.s", "watch.s")
    tr = Master(d, 0.01, event_location=True).run(t_stop)
    # reference: the same FMU sampled at its own internal steps
    ref = simulate(Diagram([FMUBlock("p", path, inputs={}, outputs={"s": signal})]), 1e-3,
                   t_stop)
    s = ref["p.s"][:, 0] - level
    k = np.nonzero(np.sign(s[1:]) != np.sign(s[:-1]))[0] + 1
    times = np.array([j.t for j in tr.jumps])
    assert len(times) == len(k) >= 3
    assert np.max(np.abs(times - ref.t[k])) < 1e-3 + 1e-9
    assert [j.edge for j in tr.jumps[:2]] in (["up", "down"], ["down", "up"])
    assert all(j.guard > 0 for j in tr.jumps)  # taken on the event's right side


@pytest.mark.skipif(not __import__("os").path.exists("/proc/self/statm"), reason="Linux RSS")
@pytest.mark.parametrize("fmi", [2, 3])
def test_event_location_with_an_fmu_keeps_memory_flat(fmu, fmi):
    """Every macro step snapshots the FMU. Unfreed FMU states grew ~290 B per step; the
    bound checked here, 1 MiB over 20 000 steps (50 B per step), catches that five times
    over; studies/benchmarks/fmu_rollback.py measures the 300 000-step growth."""
    def rss() -> int:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * 4096

    def run(t_stop):
        d = Diagram([FMUBlock("p", fmu("vdp", fmi), inputs={}, outputs={"s": "x0"}),
                     _watcher(-5.0, 1e-6)])  # never crossed: pure snapshot traffic
        d.connect("p.s", "watch.s")
        return Master(d, 1e-3, event_location=True).run(t_stop)

    run(20.0)  # the same run first: the allocator reaches its working size (trace included)
    before = rss()
    tr = run(20.0)
    assert len(tr) == 20_001 and tr.jumps == []
    assert rss() - before < 2 ** 20


@pytest.mark.parametrize("fmi", [2, 3])
def test_master_locates_a_guard_on_a_model_exchange_fmu_output(fmu, fmi):
    """The ME ball under the master's event location: the watcher's switches on h = 0.2
    (falling, then rising after the first bounce) match the analytic times; with the
    integrator restarted at every snapshot the error is CVODE's at rtol = 1e-10."""
    ball = FMUModelExchangeBlock("p", fmu("ball", fmi), outputs={"s": "h"}, rtol=1e-10)
    d = Diagram([ball, _watcher(0.2, 1e-6)])
    d.connect("p.s", "watch.s")
    tr = Master(d, 0.01, event_location=True, event_tol=1e-12).run(0.8)
    t1, b = _impacts(1)[0], 1e-6  # the edges fire at h = 0.2 -/+ the band
    v = 0.7 * 9.81 * t1  # rising after the bounce: h = v t - g t^2 / 2
    exact = [np.sqrt(2 * (0.8 + b) / 9.81),
             t1 + (v - np.sqrt(v ** 2 - 2 * 9.81 * (0.2 + b))) / 9.81]
    assert [j.edge for j in tr.jumps] == ["down", "up"]
    assert np.max(np.abs(np.array([j.t for j in tr.jumps]) - exact)) < 1e-8


def test_an_fmu_without_the_needed_interface_is_named_for_what_it_provides(tmp_path):
    import zipfile

    p = tmp_path / "se.fmu"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("modelDescription.xml", """<?xml version="1.0"?>
<fmiModelDescription fmiVersion="3.0" modelName="m" instantiationToken="{x}">
  <ScheduledExecution modelIdentifier="m"/>
  <ModelVariables><Float64 name="x" valueReference="1" causality="output"/></ModelVariables>
  <ModelStructure><Output valueReference="1"/></ModelStructure>
</fmiModelDescription>""")
    with pytest.raises(FMUError, match=r"does not provide co-simulation; it provides scheduled "
                                       r"execution \(use FMUScheduledBlock\)\.$"):
        FMUBlock("s", p)
    with pytest.raises(FMUError, match=r"does not provide model exchange; it provides "
                                       r"scheduled execution\.$"):
        FMUModelExchangeBlock("s", p)


@pytest.mark.parametrize("solver", ["cvode", "euler"])
@pytest.mark.parametrize("fmi", [2, 3])
def test_me_time_events_and_termination(fmu, fmi, solver):
    """x' = 1 reset to 0 by a time event every 0.3 s; a time event at 1.0 s asks to stop.
    The step is split at each event time, so x is exact at every communication point."""
    b = FMUModelExchangeBlock("saw", fmu("timer", fmi), parameters={"stop_time": 1.0},
                              solver=solver, fixed_step=0.01)
    tr = simulate(Diagram([b]), 0.05, 2.0)
    assert tr.meta["end"]["t"] == pytest.approx(1.0, abs=1e-12)
    assert "stop_time 1 reached" in tr.meta["end"]["reason"]
    assert tr.t[-1] == pytest.approx(1.0)  # the termination time is the last sample
    assert np.allclose(b.event_times, [0.3, 0.6, 0.9, 1.0], rtol=0, atol=1e-12)
    assert np.allclose(tr["saw.x"][:, 0], tr.t - 0.3 * np.floor(tr.t / 0.3 + 1e-9), atol=1e-9)
    assert tr["saw.ticks"][:, 0].tolist() == np.floor(tr.t / 0.3 + 1e-9).tolist()


def test_me_an_fmu_whose_next_event_does_not_advance_is_an_error(fmu):
    b = FMUModelExchangeBlock("saw", fmu("timer", 3), parameters={"period": 0.0})
    with pytest.raises(SimulationError, match=r"after the time event at t = 0 s the FMU's "
                                              r"next event time is 0 s, not later"):
        simulate(Diagram([b]), 0.1, 1.0)
    with pytest.raises(FMUError, match=r"is unusable after an earlier error"):
        b.output(0.0)


def test_an_fmu_that_cannot_serialise_rolls_back_through_handles_freed_with_them(fmu):
    import gc

    b = FMUBlock("v", fmu("vdp", 2), inputs={})
    b.can_serialize = False  # as if canSerializeFMUstate were false
    b.initialize(0.0)
    snap = b.get_state()
    b.do_step(0.0, 0.5)
    b.output(0.5)
    first = b.y["x0"].copy()
    b.set_state(snap)
    b.do_step(0.0, 0.5)
    b.output(0.5)
    assert np.array_equal(first, b.y["x0"])
    other = FMUBlock("w", fmu("vdp", 2), inputs={})
    other.can_serialize = False
    other.initialize(0.0)
    with pytest.raises(FMUError, match=r"block 'w': the state was taken from another instance"):
        other.set_state(snap)
    b.initialize(0.0)  # a new instance: the old handle is refused, and freeing it is a no-op
    with pytest.raises(FMUError, match=r"block 'v': the state was taken from another instance"):
        b.set_state(snap)
    del snap
    gc.collect()
    b.close()
    other.close()


@pytest.mark.parametrize("fmi", [2, 3])
def test_a_discarded_step_without_termination_is_an_error_with_the_log(fmu, fmi):
    b = FMUBlock("d", fmu("stopper", fmi), parameters={"discard_time": 0.25})
    with pytest.raises(SimulationError, match=r"failed in block 'd'") as err:
        simulate(Diagram([b]), 0.1, 1.0)
    cause = err.value.__cause__
    assert isinstance(cause, FMUError) and cause.status == "Discard"
    assert any("step past discard_time 0.25 refused" in m for m in cause.log)
    if fmi == 2:
        assert "was discarded and the FMU did not ask to terminate" in str(cause)
