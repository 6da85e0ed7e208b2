"""FMUs and SSPs shaped as other tools export them (issue 23, D23): Modelica-style
variable names as ports, a two-FMU algebraic loop, SSP 1.0 semantics and
``hycosim run-ssp``, each compared with an fmpy master written here.

The FMUs are ``crane`` and ``ctrl`` of fmus/models.py (our C, FMI 2.0): a mass
on a spring whose ``sensor.y[1]`` depends directly on its force ``f.u[1]``, and
a PD law ``act.f = gain.k[1] ('ref.value' - meas.y[1]) - gain.k[2] meas.y[2]``,
also with direct feedthrough: connected both ways they are an algebraic loop.
"""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hycosim.automaton import (
    Affine,
    AlgebraicLoopError,
    Diagram,
    Master,
    ParameterError,
    SimulationError,
    WiringError,
)
from hycosim.components.fmi import FMUBlock, read_ssp
from hycosim.components.fmi.ssp import LinearTransform, ValueMapping
from hycosim.studies.cli import main
from hycosim.studies.ssp_cli import choose_step, parse_set

H = 1e-3
OUTS = {"crane": ["body.x", "body.v", "sensor.y[1]", "sensor.y[2]"], "ctrl": ["act.f"]}
NS = ('xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
      'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
      'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
      'xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping"')


@pytest.fixture(scope="module")
def fmus(fmu_model):
    return {n: fmu_model(n, 2) for n in ("crane", "ctrl")}


def fmpy_jacobi(fmus, steps: int, factor: float = 1.0, offset: float = 0.0,
                start: dict | None = None, connected: bool = False) -> dict[str, np.ndarray]:
    """The crane-ctrl loop on fmpy alone, Jacobi: at every communication point both
    FMUs' outputs are read with the inputs of the last exchange, then the inputs are
    set (``crane.f.u[1] = factor * ctrl.act.f + offset``) and both step. ``start``:
    'block.variable' -> start value, set before initialisation. ``connected``: in
    initialisation mode the exchange is repeated to a fixed point (FMI's initialisation
    across the connections) before both FMUs leave it; else they leave it at their
    inputs' start values."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    f, vr = {}, {}
    for name, path in fmus.items():
        md = read_model_description(str(path))
        vr[name] = {v.name: v.valueReference for v in md.modelVariables}
        f[name] = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                            modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        f[name].instantiate()
        f[name].setupExperiment(startTime=0.0)
        for key, value in (start or {}).items():
            block, _, var = key.partition(".")
            if block == name:
                f[name].setReal([vr[name][var]], [value])
        f[name].enterInitializationMode()

    def exchange():
        y = {b: f[b].getReal([vr[b][o] for o in os]) for b, os in OUTS.items()}
        f["crane"].setReal([vr["crane"]["f.u[1]"]], [factor * y["ctrl"][0] + offset])
        f["ctrl"].setReal([vr["ctrl"]["meas.y[1]"], vr["ctrl"]["meas.y[2]"]],
                          [y["crane"][2], y["crane"][3]])
        return np.array(y["crane"] + y["ctrl"])

    last = exchange() if connected else None
    for _ in range(200 if connected else 0):
        now = exchange()
        if np.max(np.abs(now - last)) <= 1e-15 * (1 + np.max(np.abs(now))):
            break
        last = now
    for b in f.values():
        b.exitInitializationMode()
    rec = {f"{b}.{o}": np.empty(steps + 1) for b, os in OUTS.items() for o in os}
    for k in range(steps + 1):
        y = {b: f[b].getReal([vr[b][o] for o in os]) for b, os in OUTS.items()}
        for b, os in OUTS.items():
            for o, v in zip(os, y[b], strict=True):
                rec[f"{b}.{o}"][k] = v
        if k == steps:
            break
        f["crane"].setReal([vr["crane"]["f.u[1]"]], [factor * y["ctrl"][0] + offset])
        f["ctrl"].setReal([vr["ctrl"]["meas.y[1]"], vr["ctrl"]["meas.y[2]"]],
                          [y["crane"][2], y["crane"][3]])
        for b in f:
            f[b].doStep(k * H, H)
    for b in f.values():
        b.terminate()
        b.freeInstance()
    return rec


def _loop(fmus, transform=None) -> Diagram:
    d = Diagram([FMUBlock("crane", fmus["crane"]), FMUBlock("ctrl", fmus["ctrl"])])
    d.connect("crane.sensor.y[1]", "ctrl.meas.y[1]")
    d.connect("crane.sensor.y[2]", "ctrl.meas.y[2]")
    d.connect("ctrl.act.f", "crane.f.u[1]", transform=transform)
    return d


def _max_diff(trace, want) -> float:
    return max(float(np.max(np.abs(trace[k][:, 0] - v))) for k, v in want.items())


def test_fmi_names_are_the_ports(fmus):
    c = FMUBlock("crane", fmus["crane"])
    assert c.outputs == {"body.x": 1, "body.v": 1, "sensor.y[1]": 1, "sensor.y[2]": 1}
    assert c.inputs == {"f.u[1]": 1, "f.u[2]": 1} and c.feedthrough
    # inputs start at their start values and may stay unconnected
    assert c.u["f.u[2]"].tolist() == [0.25] and c.optional_inputs == {"f.u[1]", "f.u[2]"}
    k = FMUBlock("ctrl", fmus["ctrl"], parameters={"'ref.value'": 2.0})
    assert k.outputs == {"act.f": 1} and k.parameters == {"'ref.value'": [2.0]}
    g = FMUBlock("crane", fmus["crane"], group_arrays=True)
    assert g.inputs == {"f.u": 2} and g.u["f.u"].tolist() == [0.0, 0.25]
    assert g.outputs == {"body.x": 1, "body.v": 1, "sensor.y": 2}
    assert g.port_variables["outputs"]["sensor.y"] == ["sensor.y[1]", "sensor.y[2]"]


def test_connect_by_fmi_names_and_suggestions(fmus):
    d = _loop(fmus)
    assert [str(c) for c in d.connections][:1] == ["crane.sensor.y[1] -> ctrl.meas.y[1]"]
    with pytest.raises(WiringError, match=r"no output port 'act_f' \(did you mean 'act\.f'\?\)"):
        d.connect("ctrl.act_f", "crane.f.u[2]")
    with pytest.raises(WiringError, match=r"no input port 'f\.u2' \(did you mean 'f\.u\[2\]'"):
        d.connect("ctrl.act.f", "crane.f.u2")
    with pytest.raises(WiringError, match=r"`src` must be 'block\.port'; got 'crane\.'"):
        d.connect("crane.", "ctrl.meas.y[1]")
    with pytest.raises(ParameterError, match="`transform` must be a callable"):
        d.connect("crane.body.x", "crane.f.u[2]", transform=2.0)


def test_the_loop_by_fmi_names_equals_a_plain_fmpy_loop(fmus):
    with pytest.raises(AlgebraicLoopError, match="crane -> ctrl -> crane"):
        Master(_loop(fmus), H)
    steps = 400
    got = Master(_loop(fmus), H, scheme="jacobi", initialization="start").run(steps * H)
    want = fmpy_jacobi(fmus, steps)
    assert _max_diff(got, want) == 0.0
    assert np.ptp(want["crane.body.x"]) > 0.05  # it moves: the comparison means something
    # initialised across the connections (the default): the loop iterated in
    # initialisation mode, to each master's own tolerance
    got = Master(_loop(fmus), H, scheme="jacobi").run(steps * H)
    want = fmpy_jacobi(fmus, steps, connected=True)
    assert _max_diff(got, want) < 1e-9
    assert got.meta["initialization"]["loops"][0]["blocks"] == ["crane", "ctrl"]


def test_a_transformed_loop_connection_has_no_lag(fmus):
    """The transformation is on the wire: the same trace as fmpy's loop with the
    transformation in the exchange; an Affine block on the wire would lag one step."""
    steps = 400
    got = Master(_loop(fmus, LinearTransform(0.5, 0.1)), H, scheme="jacobi",
                 initialization="start").run(steps * H)
    want = fmpy_jacobi(fmus, steps, 0.5, 0.1)
    assert _max_diff(got, want) == 0.0
    lagged = Diagram([FMUBlock("crane", fmus["crane"]), FMUBlock("ctrl", fmus["ctrl"]),
                      Affine("g", 0.5, 0.1)])
    lagged.connect("crane.sensor.y[1]", "ctrl.meas.y[1]")
    lagged.connect("crane.sensor.y[2]", "ctrl.meas.y[2]")
    lagged.connect("ctrl.act.f", "g.in")
    lagged.connect("g.out", "crane.f.u[1]")
    assert _max_diff(Master(lagged, H, scheme="jacobi", initialization="start").run(steps * H),
                     want) > 1e-3


def test_start_values_are_set_before_initialisation(fmus):
    b = FMUBlock("ctrl", fmus["ctrl"], parameters={"gain.k[1]": 3.0})
    calls = []
    call, setv = b._call, b._set_values
    b._call = lambda fn, *a, **k: (calls.append(fn), call(fn, *a, **k))[1]
    b._set_values = lambda values: (calls.append(("set", sorted(values))), setv(values))[1]
    b.initialize(0.0)
    b.close()
    assert calls.index(("set", ["gain.k[1]"])) < calls.index("fmi2EnterInitializationMode")


# -- SSP ------------------------------------------------------------------------------------
def _ssd(crane: str, ctrl: str, *, system_bindings: str = "", ctrl_bindings: str = "",
         transform: str = '<ssc:LinearTransformation factor="0.5" offset="0.1"/>',
         stop: float = 0.4, annotation: str = "1e-3") -> str:
    ann = ("" if annotation is None else
           '<ssd:Annotations><ssc:Annotation type="org.openmodelica">'
           '<oms:Annotations xmlns:oms="https://raw.githubusercontent.com/OpenModelica/'
           'OMSimulator/master/schema/oms.xsd"><oms:SimulationInformation>'
           f'<oms:FixedStepMaster description="oms-ma" stepSize="{annotation}"/>'
           '</oms:SimulationInformation></oms:Annotations></ssc:Annotation>'
           '</ssd:Annotations>')
    return (f'<?xml version="1.0" encoding="UTF-8"?>'
            f'<ssd:SystemStructureDescription {NS} version="1.0" name="loop">'
            f'<ssd:System name="root"><ssd:Elements>'
            f'<ssd:Component name="crane" source="{crane}"/>'
            f'<ssd:Component name="ctrl" source="{ctrl}">{ctrl_bindings}</ssd:Component>'
            f'</ssd:Elements><ssd:Connections>'
            f'<ssd:Connection startElement="crane" startConnector="sensor.y[1]" '
            f'endElement="ctrl" endConnector="meas.y[1]"/>'
            f'<ssd:Connection startElement="crane" startConnector="sensor.y[2]" '
            f'endElement="ctrl" endConnector="meas.y[2]"/>'
            f'<ssd:Connection startElement="ctrl" startConnector="act.f" '
            f'endElement="crane" endConnector="f.u[1]">{transform}</ssd:Connection>'
            f'</ssd:Connections>{system_bindings}{ann}</ssd:System>'
            f'<ssd:DefaultExperiment startTime="0" stopTime="{stop}"/>'
            f'</ssd:SystemStructureDescription>')


def _binding(params: dict[str, float], mapping: str = "") -> str:
    ps = "".join(f'<ssv:Parameter name="{k}"><ssv:Real value="{v}"/></ssv:Parameter>'
                 for k, v in params.items())
    return (f'<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
            f'<ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>{ps}</ssv:Parameters>'
            f'</ssv:ParameterSet></ssd:ParameterValues>{mapping}</ssd:ParameterBinding>'
            f'</ssd:ParameterBindings>')


SYSTEM = _binding({"ctrl.gain.k[1]": 5.0})    # the enclosing system's binding ...
OWN = _binding({"gain.k[1]": 3.0})            # ... wins over the component's own


def _archive(path: Path, fmus, ssds: dict[str, str]) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        for name, text in ssds.items():
            z.writestr(name, text)
        for n, p in fmus.items():
            z.write(p, f"resources/{n}.fmu")
    return path


def test_run_ssp_runs_a_loop_system_with_no_options(fmus, tmp_path, capsys):
    """Scheme (Jacobi: the system is an algebraic loop, said on stderr) and step (the
    SSD's OMSimulator annotation) chosen as documented; the system's binding over the
    component's; the transformation on the loop connection without lag."""
    ssd = _ssd("resources/crane.fmu", "resources/ctrl.fmu", system_bindings=SYSTEM,
               ctrl_bindings=OWN)
    ssp = _archive(tmp_path / "loop.ssp", fmus, {"SystemStructure.ssd": ssd})
    assert main(["run-ssp", str(ssp), "--out", str(tmp_path / "o")]) == 0
    assert "algebraic loop crane -> ctrl -> crane" in capsys.readouterr().err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert (s["scheme"], s["step"], s["stop"]) == ("jacobi", 1e-3, 0.4)
    assert "stepSize in the annotation 'org.openmodelica'" in s["step_source"]
    assert s["initialization"]["mode"] == "connected"
    tr = np.load(tmp_path / "o" / "trace.npz")
    want = fmpy_jacobi(fmus, 400, 0.5, 0.1, {"ctrl.gain.k[1]": 5.0}, connected=True)
    assert max(float(np.max(np.abs(tr[k][:, 0] - v))) for k, v in want.items()) < 1e-9
    other = fmpy_jacobi(fmus, 400, 0.5, 0.1, {"ctrl.gain.k[1]": 3.0}, connected=True)
    assert float(np.max(np.abs(tr["crane.body.x"][:, 0] - other["crane.body.x"]))) > 1e-3


def test_ssd_on_disk_with_parent_sources(fmus, tmp_path):
    (tmp_path / "fmus").mkdir()
    for n, p in fmus.items():
        shutil.copy(p, tmp_path / "fmus" / f"{n}.fmu")
    (tmp_path / "system").mkdir()
    ssd = tmp_path / "system" / "loop.ssd"
    ssd.write_text(_ssd("../fmus/crane.fmu", "../fmus/ctrl.fmu", system_bindings=SYSTEM,
                        ctrl_bindings=OWN))
    d = read_ssp(ssd)
    assert d.blocks["ctrl"].parameters == {"gain.k[1]": [5.0]}
    assert main(["run-ssp", str(ssd), "--out", str(tmp_path / "o"), "--format", "npz,csv"]) == 0
    assert (tmp_path / "o" / "trace.csv").is_file()
    # the same description inside an archive may not leave it
    ssp = _archive(tmp_path / "a.ssp", fmus, {"SystemStructure.ssd": ssd.read_text()})
    with pytest.raises(ParameterError, match=r"'\.\./fmus/crane\.fmu' points outside the SSP "
                                             r"archive 'a\.ssp'"):
        read_ssp(ssp)


def test_run_ssp_options(fmus, tmp_path, capsys):
    base = _ssd("resources/crane.fmu", "resources/ctrl.fmu", annotation=None, stop=2e-4)
    second = _ssd("resources/crane.fmu", "resources/ctrl.fmu", transform="", stop=0.05)
    ssp = _archive(tmp_path / "two.ssp", fmus,
                   {"SystemStructure.ssd": base, "Variant.ssd": second})
    out = str(tmp_path / "o")
    # no annotation: the FMUs' default step (1e-3 s), never longer than the run (2e-4 s);
    # (the overview figure, most of a run's time, is checked in tests/studies/test_ssp_cli)
    assert main(["run-ssp", str(ssp), "--out", out, "--no-figures"]) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["step"] == pytest.approx(2e-4) and "shortened from 0.001" in s["step_source"]
    # --ssd, --set, --scheme, --initialization
    assert main(["run-ssp", str(ssp), "--ssd", "Variant", "--set", "ctrl.gain.k[2]=0",
                 "--initialization", "start", "--out", out, "--force", "--no-figures"]) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert (s["ssd"], s["stop"]) == ("Variant.ssd", 0.05)
    tr = np.load(tmp_path / "o" / "trace.npz")
    want = fmpy_jacobi(fmus, 50, start={"ctrl.gain.k[2]": 0.0})
    assert float(np.max(np.abs(tr["crane.body.x"][:, 0] - want["crane.body.x"]))) == 0.0
    capsys.readouterr()
    assert main(["run-ssp", str(ssp), "--scheme", "gauss-seidel", "--out", out]) == 2
    assert "use --scheme jacobi" in capsys.readouterr().err
    assert main(["run-ssp", str(ssp), "--ssd", "Nope", "--out", out]) == 2
    assert "holds SystemStructure.ssd, Variant.ssd" in capsys.readouterr().err
    assert main(["run-ssp", str(ssp), "--set", "k=1", "--out", out]) == 2
    assert "`--set` must be COMPONENT.VARIABLE=VALUE (e.g. plant.k=2); got 'k=1'" \
        in capsys.readouterr().err
    assert main(["run-ssp", str(ssp), "--set", "crame.x=1", "--out", out]) == 2
    assert "did you mean 'crane'" in capsys.readouterr().err


def test_parse_set_and_choose_step():
    assert parse_set(["a.b[1]=2", "a.c=0.5", "a.d=true", "a.e=x=y"]) == {
        "a.b[1]": 2, "a.c": 0.5, "a.d": True, "a.e": "x=y"}
    d = SimpleNamespace(ssp=None, blocks={"b": SimpleNamespace(md=SimpleNamespace(
        defaultExperiment=SimpleNamespace(stepSize="0.001")))})
    assert choose_step(d, 0.0, 0.0025, None)[0] == pytest.approx(0.0025 / 3)
    assert choose_step(d, 0.0, 0.004, None) == (pytest.approx(1e-3),
                                                 "the smallest default step of the FMUs")
    assert choose_step(d, 0.0, 1.0, 0.3) == (0.3, "--step")
    d.blocks = {}
    with pytest.raises(ParameterError, match="give --step"):
        choose_step(d, 0.0, 1.0, None)


def test_parameter_mapping_and_nested_system(fmus, tmp_path):
    """A ParameterMapping renames ('k1' -> 'gain.k[1]', with a linear transformation)
    and leaves unmapped names as they are; a nested system is flattened: its component
    is named 'loop/ctrl', its connectors pass the signals through (with the unit
    conversion between them), and the result equals the flat system."""
    mapping = ('<ssd:ParameterMapping><ssm:ParameterMapping>'
               '<ssm:MappingEntry source="k1" target="gain.k[1]">'
               '<ssc:LinearTransformation factor="2" offset="1"/></ssm:MappingEntry>'
               '</ssm:ParameterMapping></ssd:ParameterMapping>')
    flat = _ssd("resources/crane.fmu", "resources/ctrl.fmu", transform="", stop=0.05,
                ctrl_bindings=_binding({"k1": 2.0, "gain.k[2]": 0.5}, mapping))
    d = read_ssp(_archive(tmp_path / "m.ssp", fmus, {"SystemStructure.ssd": flat}))
    assert d.blocks["ctrl"].parameters == {"gain.k[1]": [5.0], "gain.k[2]": [0.5]}
    want = Master(d, H, scheme="jacobi").run(0.05)
    conn = ('<ssd:Connectors><ssd:Connector name="y1" kind="input"/>'
            '<ssd:Connector name="y2" kind="input"/>'
            '<ssd:Connector name="f" kind="output"><ssc:Real unit="kN"/></ssd:Connector>'
            '</ssd:Connectors>')
    inner = (f'<ssd:System name="loop">{conn}<ssd:Elements>'
             f'<ssd:Component name="ctrl" source="resources/ctrl.fmu">'
             f'{_binding({"k1": 2.0, "gain.k[2]": 0.5}, mapping)}</ssd:Component>'
             f'</ssd:Elements><ssd:Connections>'
             f'<ssd:Connection startConnector="y1" endElement="ctrl" '
             f'endConnector="meas.y[1]"/>'
             f'<ssd:Connection startConnector="y2" endElement="ctrl" '
             f'endConnector="meas.y[2]"/>'
             f'<ssd:Connection startElement="ctrl" startConnector="act.f" '
             f'endConnector="f"><ssc:LinearTransformation factor="0.001"/></ssd:Connection>'
             f'</ssd:Connections></ssd:System>')
    units = ('<ssd:Units><ssc:Unit name="kN"><ssc:BaseUnit kg="1" m="1" s="-2" '
             'factor="1000"/></ssc:Unit><ssc:Unit name="N"><ssc:BaseUnit kg="1" m="1" '
             's="-2"/></ssc:Unit></ssd:Units>')
    nested = (f'<?xml version="1.0"?><ssd:SystemStructureDescription {NS} version="1.0" '
              f'name="n"><ssd:System name="root"><ssd:Elements>'
              f'<ssd:Component name="crane" source="resources/crane.fmu"><ssd:Connectors>'
              f'<ssd:Connector name="f.u[1]" kind="input"><ssc:Real unit="N"/>'
              f'</ssd:Connector></ssd:Connectors></ssd:Component>{inner}</ssd:Elements>'
              f'<ssd:Connections>'
              f'<ssd:Connection startElement="crane" startConnector="sensor.y[1]" '
              f'endElement="loop" endConnector="y1"/>'
              f'<ssd:Connection startElement="crane" startConnector="sensor.y[2]" '
              f'endElement="loop" endConnector="y2"/>'
              f'<ssd:Connection startElement="loop" startConnector="f" endElement="crane" '
              f'endConnector="f.u[1]"/></ssd:Connections></ssd:System>{units}'
              f'<ssd:DefaultExperiment startTime="0" stopTime="0.05"/>'
              f'</ssd:SystemStructureDescription>')
    n = read_ssp(_archive(tmp_path / "n.ssp", fmus, {"SystemStructure.ssd": nested}))
    assert sorted(n.blocks) == ["crane", "loop/ctrl"]
    assert n.blocks["loop/ctrl"].parameters == {"gain.k[1]": [5.0], "gain.k[2]": [0.5]}
    into = next(c for c in n.connections if c.dst == "crane")
    assert into.transform(np.array([2.0]))[0] == pytest.approx(2.0)  # 0.001 then kN -> N
    got = Master(n, H, scheme="jacobi").run(0.05)
    np.testing.assert_allclose(got["crane.body.x"], want["crane.body.x"], rtol=0, atol=1e-15)


def test_value_mapping():
    m = ValueMapping({1: 10, 2: 20})
    assert m(np.array([0.0, 1.0, 2.0])).tolist() == [0.0, 10.0, 20.0]
    assert m == ValueMapping({1.0: 10.0, 2.0: 20.0}) and "ValueMapping" in repr(m)


def test_string_and_binary_ports_appear_in_the_trace(tmp_path, fmu_model):
    """FMI 3 String and Binary variables are ports of one str / bytes: wired from one
    FMU to another, recorded as object arrays, saved to .npz (numpy text) and CSV."""
    from hycosim.automaton.trace import Trace

    path = fmu_model("types", 3)
    a, b = FMUBlock("a", path), FMUBlock("b", path)
    assert a.inputs["u_String"] == 1 and a.u["u_Binary"].tolist() == [b"\x00"]
    d = Diagram([a, b])
    d.set_input("a.u_String", ["from a"])
    d.set_input("a.u_Binary", [b"\xca\x00\xfe"])
    d.connect("a.y_String", "b.u_String")
    d.connect("a.y_Binary", "b.u_Binary")
    tr = Master(d, 0.1, record=["b.y_String", "b.y_Binary", "a.q_String", "a.y_Float64"]
                ).run(0.2)
    assert tr["b.y_String"].dtype == object and tr["b.y_String"][:, 0].tolist() == ["from a"] * 3
    assert tr["b.y_Binary"][:, 0].tolist() == [b"\xca\x00\xfe"] * 3
    assert tr["a.q_String"][:, 0].tolist() == ["start"] * 3
    back = Trace.load_npz(tr.save_npz(tmp_path / "t.npz"))
    assert back["b.y_String"][:, 0].tolist() == ["from a"] * 3
    assert back["b.y_Binary"][:, 0].tolist() == [b"\xca\x00\xfe"] * 3
    assert "from a" in tr.save_csv(tmp_path / "t.csv").read_text()
    with pytest.raises(SimulationError, match=r"block 'c'.*'u_String' is a String variable; "
                                              r"got np\.float64\(3\.0\)"):
        d2 = Diagram([FMUBlock("c", path)])
        d2.blocks["c"].u["u_String"] = np.array([3.0])
        Master(d2, 0.1).run(0.1)
