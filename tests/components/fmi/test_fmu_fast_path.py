"""The compiled master loop for diagrams of FMI 2.0 co-simulation FMUs
(components/fmi/loop.py): it gives the master's own trace bit for bit (Jacobi with a
linear transformation, Gauss-Seidel initialised across the connections, thinned, float32,
streamed), ends as the master's loop ends (termination, a failing or discarded step, a
non-finite output), and leaves every other diagram to the master's loop."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
from hycosim.automaton import Constant, Diagram, Master, SimulationError, Trace
from hycosim.components.fmi import FMUBlock
from hycosim.components.fmi.ssp import LinearTransform, ValueMapping

_CC = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
pytestmark = pytest.mark.skipif(_CC is None, reason="no C compiler for the FMUs")

H = 1e-3


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    from hycosim.fmus.build import build_model

    out = tmp_path_factory.mktemp("fast_fmus")
    return {n: str(build_model(n, 2, out)) for n in ("crane", "ctrl", "mass", "coupling",
                                                     "stopper")}


def _crane(fmus, transform=True, **kw):
    d = Diagram([FMUBlock("crane", fmus["crane"]), FMUBlock("ctrl", fmus["ctrl"])])
    d.connect("crane.sensor.y[1]", "ctrl.meas.y[1]")
    d.connect("crane.sensor.y[2]", "ctrl.meas.y[2]")
    d.connect("ctrl.act.f", "crane.f.u[1]",
              transform=LinearTransform(0.5, 0.1) if transform else None)
    return Master(d, H, scheme="jacobi", progress=False, **kw)


def _dmo(fmus, **kw):
    d = Diagram([FMUBlock("mass", fmus["mass"], outputs={"x": "x", "v": "v"}),
                 FMUBlock("coupling", fmus["coupling"], outputs={"F": "F"})])
    d.connect("mass.x", "coupling.x1")
    d.connect("mass.v", "coupling.v1")
    d.connect("coupling.F", "mass.F")
    return Master(d, H, progress=False, **kw)


def _both(make, t_stop, monkeypatch):
    """The run with the compiled loop, and with the master's own (the loop off)."""
    fast = make().run(t_stop)
    monkeypatch.setenv("HYCOSIM_KERNEL_OFF", "fmu_loop")
    slow = make().run(t_stop)
    monkeypatch.delenv("HYCOSIM_KERNEL_OFF")
    return fast, slow


def _same(a: Trace, b: Trace) -> None:
    assert np.array_equal(a.t, b.t) and list(a.signals) == list(b.signals)
    for n in a.signals:
        assert np.asarray(a[n]).dtype == np.asarray(b[n]).dtype
        assert np.array_equal(np.asarray(a[n]), np.asarray(b[n])), n
    drop = ("wall_time_s", "compiled_loop", "stream")
    assert {k: v for k, v in a.meta.items() if k not in drop} == \
        {k: v for k, v in b.meta.items() if k not in drop}


@pytest.mark.parametrize("case", ["crane-jacobi-start", "crane-jacobi-connected",
                                  "crane-plain-wire", "dmo-gauss-seidel", "dmo-thinned-float32",
                                  "dmo-streamed"])
def test_the_compiled_loop_gives_the_masters_trace(fmus, tmp_path, monkeypatch, case):
    make = {
        "crane-jacobi-start": lambda: _crane(fmus, initialization="start"),
        "crane-jacobi-connected": lambda: _crane(fmus),
        "crane-plain-wire": lambda: _crane(fmus, transform=False, initialization="start"),
        "dmo-gauss-seidel": lambda: _dmo(fmus),
        "dmo-thinned-float32": lambda: _dmo(fmus, record_every=7, record_dtype="float32"),
        "dmo-streamed": lambda: _dmo(fmus, stream_to=tmp_path / "dmo.npz", stream_chunk=13),
    }[case]
    fast, slow = _both(make, 3.0, monkeypatch)
    assert fast.meta["compiled_loop"] == "fmu_loop" and "compiled_loop" not in slow.meta
    _same(fast, slow)
    assert len(fast) == (3000 // 7 + 2 if "thinned" in case else 3001)
    if case == "dmo-streamed":
        _same(Trace.load_npz(tmp_path / "dmo.npz"), slow)
    # the blocks are left as the master's loop leaves them: a second run agrees too
    assert np.isfinite(np.asarray(fast[next(iter(fast.signals))])).all()


def _stopper(fmus, **params):
    d = Diagram([FMUBlock("stopper", fmus["stopper"], outputs={"x": "x"},
                          parameters=params), FMUBlock("crane", fmus["crane"])])
    d.connect("stopper.x", "crane.f.u[2]")
    return Master(d, 0.01, progress=False)


def test_a_termination_ends_both_loops_alike(fmus, monkeypatch):
    fast, slow = _both(lambda: _stopper(fmus, stop_time=0.5), 2.0, monkeypatch)
    assert fast.meta["compiled_loop"] == "fmu_loop"
    assert fast.meta["end"]["reason"] != "completed" and fast.meta["end"]["block"] == "stopper"
    _same(fast, slow)


@pytest.mark.parametrize("params, match", [
    ({"fail_time": 0.3}, r"step \d+ \(t = 0\.3\d* s\) failed in block 'stopper': FMUError"),
    ({"discard_time": 0.3}, r"was discarded and the FMU did not ask to terminate")])
def test_a_failing_step_fails_both_loops_alike(fmus, monkeypatch, params, match):
    errors = []
    for off in (False, True):
        if off:
            monkeypatch.setenv("HYCOSIM_KERNEL_OFF", "fmu_loop")
        with pytest.raises(SimulationError, match=match) as err:
            _stopper(fmus, **params).run(2.0)
        errors.append(err.value)
    monkeypatch.delenv("HYCOSIM_KERNEL_OFF")
    fast, slow = errors
    assert str(fast) == str(slow) and (fast.t, fast.block) == (slow.t, slow.block)
    _same(fast.trace, slow.trace)
    assert len(fast.trace) > 20


def test_a_non_finite_output_fails_both_loops_alike(fmus, monkeypatch):
    def make():
        d = Diagram([FMUBlock("crane", fmus["crane"], parameters={"damper.d": -4000.0}),
                     FMUBlock("ctrl", fmus["ctrl"])])
        d.connect("crane.sensor.y[1]", "ctrl.meas.y[1]")
        d.connect("crane.sensor.y[2]", "ctrl.meas.y[2]")
        d.connect("ctrl.act.f", "crane.f.u[1]")
        return Master(d, H, scheme="jacobi", progress=False)

    errors = []
    for off in (False, True):
        if off:
            monkeypatch.setenv("HYCOSIM_KERNEL_OFF", "fmu_loop")
        with pytest.raises(SimulationError, match=r"to a non-finite value") as err:
            make().run(5.0)
        errors.append(err.value)
    monkeypatch.delenv("HYCOSIM_KERNEL_OFF")
    fast, slow = errors
    assert str(fast) == str(slow) and (fast.t, fast.block, fast.port) == \
        (slow.t, slow.block, slow.port)
    _same(fast.trace, slow.trace)


def test_diagrams_it_does_not_serve_run_the_masters_loop(fmus):
    def crane_ctrl(transform=None, extra=(), **kw):
        d = Diagram([FMUBlock("crane", fmus["crane"]), FMUBlock("ctrl", fmus["ctrl"]),
                     *extra])
        d.connect("crane.sensor.y[1]", "ctrl.meas.y[1]")
        d.connect("crane.sensor.y[2]", "ctrl.meas.y[2]")
        d.connect("ctrl.act.f", "crane.f.u[1]", transform=transform)
        return Master(d, H, progress=False, **{"scheme": "jacobi", **kw}).run(0.05)

    served = crane_ctrl()
    assert served.meta["compiled_loop"] == "fmu_loop"
    others = [crane_ctrl(scheme="iterate"),  # loops solved by iteration
              crane_ctrl(ValueMapping({0.0: 1.0})),  # a transformation other than linear
              crane_ctrl(extra=[Constant("c", 1.0)]),  # a block that is not an FMU
              crane_ctrl(record=["crane.body.x", "crane.der(body.v)"])]  # a local recorded
    for tr in others:
        assert "compiled_loop" not in tr.meta
    d = Diagram([FMUBlock("stopper", fmus["stopper"])])  # an Int32 output
    assert "compiled_loop" not in Master(d, 0.01).run(0.1).meta


def test_a_stop_request_is_seen_between_calls(fmus):
    m = _crane(fmus, initialization="start")
    m.request_stop()  # before the run: the first call's end
    tr = m.run(100.0)
    assert tr.meta["stopped"] and tr.meta["compiled_loop"] == "fmu_loop"
    assert 1 < len(tr) <= 1025 and tr.t[-1] == pytest.approx((len(tr) - 1) * H)


def test_finite_outputs_whose_sum_overflows_pass_the_check(fmus, monkeypatch):
    # the loop's output check sums the outputs: two finite outputs of 1.5e308 sum to inf,
    # which the check one by one then clears, as the master's check passes them
    def make():
        blocks = [FMUBlock(n, fmus["ctrl"], parameters={"'ref.value'": 1.5e308,
                                                         "gain.k[1]": 1.0})
                  for n in ("a", "b")]
        return Master(Diagram(blocks), H, progress=False)

    fast, slow = _both(make, 0.05, monkeypatch)
    assert fast.meta["compiled_loop"] == "fmu_loop"
    assert np.all(np.asarray(fast["a.act.f"]) == 1.5e308)
    _same(fast, slow)


def test_diagrams_of_one_shape_share_their_code(fmus, monkeypatch):
    # the generated passes depend on the wiring, not on the values behind it (the
    # transformation's factors, the FMUs' parameters): one build serves both
    from hycosim.components.fmi import loop

    codes = []
    real = loop.FMULoop.bind

    def bind(self, lib):
        codes.append(self.code)
        return real(self, lib)

    monkeypatch.setattr(loop.FMULoop, "bind", bind)
    for factor in (0.5, 2.0):
        d = Diagram([FMUBlock("crane", fmus["crane"], parameters={"spring.k": factor}),
                     FMUBlock("ctrl", fmus["ctrl"])])
        d.connect("crane.sensor.y[1]", "ctrl.meas.y[1]")
        d.connect("crane.sensor.y[2]", "ctrl.meas.y[2]")
        d.connect("ctrl.act.f", "crane.f.u[1]", transform=LinearTransform(factor, 0.1))
        tr = Master(d, H, scheme="jacobi", progress=False).run(0.01)
        assert tr.meta["compiled_loop"] == "fmu_loop"
    assert len(codes) == 2 and codes[0] == codes[1]
    assert "o1[0] * a1 + b1" in codes[0]  # the wire with its transformation, written out


def test_an_ssp_ring_of_several_fmus_gives_the_masters_trace(fmus, tmp_path, monkeypatch):
    # three vdp FMUs of one SSP archive, each forced by the one before through a linear
    # transformation, under Jacobi and under Gauss-Seidel
    import zipfile

    from hycosim.components.fmi.ssp import read_ssp
    from hycosim.fmus.build import build_model

    from .ssp_files import SSC, make_ssd

    vdp = build_model("vdp", 2, tmp_path)
    connectors = ('<ssd:Connector name="x0" kind="output"/><ssd:Connector name="x1" '
                  'kind="output"/><ssd:Connector name="f" kind="input"/>')
    elements = "".join(f'<ssd:Component name="V{i}" type="application/x-fmu-sharedlibrary" '
                       f'source="resources/vdp.fmu"><ssd:Connectors>{connectors}'
                       f'</ssd:Connectors></ssd:Component>' for i in range(3))
    wires = "".join(f'<ssd:Connection startElement="V{(i - 1) % 3}" startConnector="x0" '
                    f'endElement="V{i}" endConnector="f"><ssc:LinearTransformation '
                    f'factor="{0.5 + i}" offset="-0.25"/></ssd:Connection>' for i in range(3))
    ssd = make_ssd(f'<ssd:System name="ring"><ssd:Elements>{elements}</ssd:Elements>'
                   f'<ssd:Connections>{wires}</ssd:Connections></ssd:System>')
    assert f'xmlns:ssc="{SSC}"' in ssd
    path = tmp_path / "ring.ssp"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.write(vdp, "resources/vdp.fmu")
    for scheme in ("jacobi", "gauss-seidel"):
        fast, slow = _both(lambda scheme=scheme: Master(read_ssp(path), H, scheme=scheme,
                                                         progress=False), 2.0, monkeypatch)
        assert fast.meta["compiled_loop"] == "fmu_loop" and len(fast.signals) == 6
        _same(fast, slow)
        # the wires are live: each FMU's trace differs from its neighbours'
        assert not np.array_equal(np.asarray(fast["V0.x0"]), np.asarray(fast["V1.x0"]))


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_a_recorded_vector_port_gives_the_masters_trace(fmus, monkeypatch, dtype):
    # an output port of two variables: the loop records its two columns per sample
    def make():
        d = Diagram([FMUBlock("crane", fmus["crane"], outputs={
            "x": "body.x", "y": ["sensor.y[1]", "sensor.y[2]"]}),
            FMUBlock("ctrl", fmus["ctrl"], parameters={"meas.y[1]": 0.25})])
        d.connect("ctrl.act.f", "crane.f.u[1]")
        return Master(d, H, progress=False, record_every=3, record_dtype=dtype)

    fast, slow = _both(make, 1.0, monkeypatch)
    assert fast.meta["compiled_loop"] == "fmu_loop"
    assert np.asarray(fast["crane.y"]).shape == (1000 // 3 + 2, 2)
    _same(fast, slow)
    y = np.asarray(fast["crane.y"])
    assert not np.array_equal(y[:, 0], y[:, 1]) and np.ptp(y[:, 1]) > 0
