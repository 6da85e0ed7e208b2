"""FMI 3.0 intermediate update (``fmi3IntermediateUpdateCallback``): the ``bounce`` FMU,
which provides it, calls the callback at the start of each ``doStep`` and after each
accepted RK4 sub-step and impact, and ends its step where the master asks; the master
asks it to end its step at another ball's impact. Against the FMU's sub-step schedule
and the closed form of both balls; an FMU without intermediate update gets no callback."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import fmi3
from hycosim.automaton import Diagram, Master
from hycosim.automaton.exceptions import FMUError, ParameterError
from hycosim.components.fmi import FMUBlock
from hycosim.fmus.build import build_model

E, V_MIN, H0 = 0.7, 0.1, 1.0


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("intermediate_fmus")
    return {m: build_model(m, 3, out) for m in ("bounce", "stair")}


def impacts(g: float, t_stop: float):
    """Closed form: the impact times of a ball dropped from H0 at rest (flights of
    2 v / g between them, at rest below V_MIN)."""
    t, v, out = math.sqrt(2 * H0 / g), math.sqrt(2 * g * H0), []
    while t <= t_stop:
        out.append(t)
        v *= E
        if v < V_MIN:
            break
        t += 2 * v / g
    return out


def ball_state(g: float, t: float):
    """Closed form: (h, v) of the ball at t (between impacts: a parabola)."""
    ts = [0.0] + impacts(g, t)
    t0 = max(x for x in ts if x <= t)
    k = len([x for x in ts if 0.0 < x <= t0])
    v0 = 0.0 if k == 0 else math.sqrt(2 * g * H0) * E ** k
    h0 = H0 if k == 0 else 0.0
    tau = t - t0
    return h0 + v0 * tau - g * tau * tau / 2, v0 - g * tau


def sub_steps(t0: float, stop: float, h_int: float, hits: list[float]):
    """The FMU's schedule of callbacks in one doStep from t0 to stop: t0, then the end
    of each RK4 sub-step of h_int (the last one cut at stop), or the impact where one
    lies in a sub-step (doStep returns there, early return being allowed)."""
    ts, t = [t0], t0
    while t < stop - 1e-13:
        nxt = min(t + h_int, stop)
        hit = [x for x in hits if t < x <= nxt]
        if hit:
            return ts + [hit[0]], hit[0]
        t = nxt
        ts.append(t)
    return ts, stop


def test_the_callback_runs_at_each_sub_step_with_increasing_times(fmus):
    """(a) One doStep of 0.2 s with 0.05 s sub-steps: the callback at 0, 0.05, ..., 0.2
    with the heights of the closed form; then a run whose steps hold an impact: per
    doStep the times increase and are the FMU's schedule (24 calls in 1 s)."""
    g, h_int = 9.81, 0.05
    seen: list[tuple[float, float, float]] = []
    b = FMUBlock("ball", fmus["bounce"], parameters={"h_int": h_int},
                 on_intermediate=lambda t, v: seen.append((t, v["h"][0], v["v"][0])))
    assert b.intermediate_update and b.intermediate_variables == ["h", "v"]
    b.initialize(0.0)
    try:
        b.do_step(0.0, 0.2)
        np.testing.assert_allclose(b.intermediate_times, [0.0, 0.05, 0.1, 0.15, 0.2],
                                   atol=1e-12)
        assert [t for t, _, _ in seen] == b.intermediate_times
        np.testing.assert_allclose([(h, v) for _, h, v in seen],
                                   [ball_state(g, t) for t, _, _ in seen], atol=1e-12)
        assert b.get_value("updates") == [5] and b.early_returns == []
    finally:
        b.close()

    b = FMUBlock("ball", fmus["bounce"], parameters={"h_int": h_int})
    tr = Master(Diagram([b]), 0.5, record=["ball.updates"]).run(1.0)  # impact taken inside
    hits = impacts(g, 1.0)
    want: list[float] = []
    for t0, t1 in ((0.0, 0.5), (0.5, 1.0)):
        t = t0
        while t < t1 - 1e-12:
            ts, t = sub_steps(t, t1, h_int, hits)
            want += ts
            assert np.all(np.diff(ts) > 0)
    assert len(want) == 24 and b.intermediate_times[-1] == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(b.intermediate_times, want, atol=1e-12)
    assert tr["ball.updates"][-1, 0] == 24  # the FMU's own count


def two_balls(path, **kw):
    """``a`` (g = 9.81) before ``c`` (g = 4) in the evaluation order: ``c`` is stepped
    after ``a`` has returned early at an impact."""
    a = FMUBlock("a", path)
    c = FMUBlock("c", path, parameters={"g": 4.0}, **kw)
    return Diagram([a, c]), a, c


def count_rollbacks(block) -> list[int]:
    n = [0]
    restore = block.set_state

    def counted(state):
        n[0] += 1
        restore(state)
    block.set_state = counted
    return n


def test_an_early_return_the_master_asks_for_ends_the_step_at_the_other_balls_impact(fmus):
    """(b) With a 0.5 s macro step, ``a``'s impacts fall inside ``c``'s steps: the master
    asks ``c`` (through the callback) to return at each, and ``c``'s step ends there to
    1e-9; ``c``'s state at ``a``'s events is the closed form, the run is the one in which
    ``c`` has no callback (rolled back and stepped again to each of ``a``'s impacts)."""
    d, a, c = two_balls(fmus["bounce"])
    rb = count_rollbacks(c)
    sig = ["a.h", "a.v", "c.h", "c.v"]
    tr = Master(d, 0.5, event_location=True, record=[*sig, "c.returns"]).run(3.0)
    ia, ic = impacts(9.81, 3.0), impacts(4.0, 3.0)
    assert len(ia) == 11 and len(ic) == 4
    np.testing.assert_allclose([e.t for e in tr.events], sorted(ia + ic), atol=1e-12)
    # c was asked at a's impacts inside its steps and ended each of those steps there
    # (where c's own impact came first it returned at its impact: c's event)
    asked = [(x, r) for x, r in c.early_returns if r >= x - 1e-9]
    assert len(asked) == len(ia)  # every impact of a (none is on the 0.5 s grid)
    for x, r in asked:
        assert min(abs(x - t) for t in ia) < 1e-12 and abs(r - x) < 1e-9
    assert tr["c.returns"][-1, 0] == len(asked)  # the FMU's own count
    assert rb[0] == 0  # c never rolled back
    for e in tr.events:
        if e.blocks == ("a",):
            hc, vc = ball_state(4.0, e.t)
            assert abs(e.pre["c.h"][0] - hc) < 1e-9 and abs(e.pre["c.v"][0] - vc) < 1e-9
    hc, vc = ball_state(4.0, 3.0)
    assert abs(tr["c.h"][-1, 0] - hc) < 1e-9 and abs(tr["c.v"][-1, 0] - vc) < 1e-9

    d2, _, c2 = two_balls(fmus["bounce"], intermediate_update=False)
    rb2 = count_rollbacks(c2)
    ref = Master(d2, 0.5, event_location=True, record=[*sig, "c.updates"]).run(3.0)
    assert c2.intermediate_times == [] and ref["c.updates"][-1, 0] == 0
    np.testing.assert_allclose([e.t for e in ref.events], [e.t for e in tr.events],
                               atol=1e-12)
    for k in sig:  # the same sub-steps either way (measured: identical)
        np.testing.assert_allclose(tr[k], ref[k], atol=1e-12)
    assert rb2[0] == len(ia)  # without the callback c is rolled back there instead


def capture_instantiate(monkeypatch) -> list[dict]:
    calls: list[dict] = []
    real = fmi3.FMU3Slave.instantiate

    def spy(self, *args, **kwargs):
        calls.append(dict(kwargs))
        return real(self, *args, **kwargs)
    monkeypatch.setattr(fmi3.FMU3Slave, "instantiate", spy)
    return calls


def test_an_fmu_that_does_not_provide_it_gets_no_callback(fmus, monkeypatch):
    """(c) ``stair`` declares providesIntermediateUpdate="false": it is instantiated with
    no callback (fmpy passes NULL) and runs as before; ``bounce`` with the callback
    switched off gets none either and runs exactly as with it (no early return asked)."""
    calls = capture_instantiate(monkeypatch)
    s = FMUBlock("stair", fmus["stair"])
    assert s.intermediate_update is False and s.intermediate_variables == []
    tr = Master(Diagram([s]), 0.5, event_location=True).run(2.0)
    assert "intermediateUpdate" not in calls[-1] and s.intermediate_times == []
    assert len(tr.events) == 6 and tr["stair.steps"][-1, 0] == 6

    off = FMUBlock("ball", fmus["bounce"], intermediate_update=False)
    sig = ["ball.h", "ball.v", "ball.bounces"]
    t_off = Master(Diagram([off]), 0.5, event_location=True,
                   record=[*sig, "ball.updates"]).run(3.0)
    assert "intermediateUpdate" not in calls[-1]
    assert off.intermediate_times == [] and t_off["ball.updates"][-1, 0] == 0
    on = FMUBlock("ball", fmus["bounce"])
    t_on = Master(Diagram([on]), 0.5, event_location=True, record=sig).run(3.0)
    assert calls[-1]["requiredIntermediateVariables"] == [1, 2]  # h and v
    # one call per 0.01 s sub-step while the ball flies (it rests from 2.5 s), and more
    assert len(on.intermediate_times) > 250 and on.early_returns == []
    for k in sig:
        np.testing.assert_array_equal(t_on[k], t_off[k])
    assert [e.t for e in t_on.events] == [e.t for e in t_off.events]


def test_bad_settings_and_a_failing_hook_are_refused(fmus):
    with pytest.raises(ParameterError, match=r"`intermediate_update`: the FMU "
                                             r"'stair-fmi3.fmu' does not declare "
                                             r"providesIntermediateUpdate"):
        FMUBlock("s", fmus["stair"], intermediate_update=True)
    with pytest.raises(ParameterError, match=r"`intermediate_update` must be True, False or "
                                             r"None; got 'yes'"):
        FMUBlock("b", fmus["bounce"], intermediate_update="yes")
    with pytest.raises(ParameterError, match=r"`on_intermediate` must be a callable "
                                             r"hook\(t, values\) or None; got int"):
        FMUBlock("b", fmus["bounce"], on_intermediate=3)
    with pytest.raises(ParameterError, match=r"`on_intermediate` needs the "
                                             r"intermediate-update callback"):
        FMUBlock("b", fmus["bounce"], intermediate_update=False, on_intermediate=print)

    def bad(t, values):
        if t > 0.1:
            raise ZeroDivisionError("boom")
    b = FMUBlock("b", fmus["bounce"], on_intermediate=bad)
    b.initialize(0.0)
    with pytest.raises(FMUError, match=r"the intermediate-update callback failed: "
                                       r"ZeroDivisionError: boom"):
        b.do_step(0.0, 0.3)
    with pytest.raises(FMUError, match=r"unusable after an earlier error \(the "
                                       r"intermediate-update callback failed\)"):
        b.do_step(0.3, 0.3)
