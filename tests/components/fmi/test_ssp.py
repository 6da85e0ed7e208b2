"""SSP import and export (components.fmi.ssp, read_ssp / write_ssp, hycosim run-ssp).

The systems are two instances of our Van der Pol FMU (fmus/models/vdp, FMI 2.0,
forcing input ``f``): A drives B through a wire with a linear transformation or
a unit conversion, B's ``mu`` comes from an ``.ssv`` parameter set.
"""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hycosim.automaton import Affine, Constant, Diagram, Master, ParameterError, ShapeError
from hycosim.components.fmi import FMUBlock, read_ssp, write_ssp
from hycosim.components.fmi.ssp import LinearTransform
from hycosim.studies.cli import main

from tests.components.fmi.ssp_files import (
    PARAMS,
    VALID_PARAMS,
    make_system,
    pack_ssp,
)
from tests.helpers import ROOT


@pytest.fixture(scope="module")
def vdp(fmu_model):
    return fmu_model("vdp", 2)


def _by_hand(vdp: Path) -> Diagram:
    d = Diagram()
    d.add(FMUBlock("A", vdp, inputs={}, outputs={"x0": "x0", "x1": "x1"}))
    d.add(FMUBlock("B", vdp, inputs={"f": "f"}, outputs={"x0": "x0", "x1": "x1"},
                   parameters={"mu": 2.5}))
    d.add(Affine("gain", 0.5, 0.25))
    d.connect("A.x0", "gain.in")
    d.connect("gain.out", "B.f")
    return d


def _run(d: Diagram, stop: float = 2.0, h: float = 0.01):
    return Master(d, h, record={"a": "A.x0", "b0": "B.x0", "b1": "B.x1"}).run(stop)


def test_ssp_with_linear_transformation_and_ssv_equals_the_diagram_by_hand(vdp, tmp_path):
    d = read_ssp(pack_ssp(tmp_path / "two.ssp", vdp, make_system()[0]))
    assert sorted(d.blocks) == ["A", "B"]  # the transformation is on the wire itself
    fn = d.connections[0].transform
    assert (fn.factor, fn.offset) == (0.5, 0.25)
    assert d.blocks["B"].parameters == {"mu": [2.5]}
    assert d.default_experiment == (0.0, 2.0)
    got, want = _run(d), _run(_by_hand(vdp))
    for k in ("a", "b0", "b1"):
        np.testing.assert_allclose(got[k], want[k], rtol=0, atol=1e-12)
    # the test can fail: without the transformation and the parameter B moves otherwise
    plain = Diagram([FMUBlock("A", vdp, inputs={}), FMUBlock("B", vdp)])
    plain.connect("A.x0", "B.f")
    assert np.max(np.abs(_run(plain)["b0"] - want["b0"])) > 1e-2


def test_system_level_inline_and_prefixed_bindings(vdp, tmp_path):
    """A system binding names 'Component.variable' and wins over the component's own (SSP
    1.0: the enclosing system's binding takes precedence); an inline set with a prefix;
    a bound input connector that is not connected is a fixed input."""
    inline = ('<ssd:ParameterBindings><ssd:ParameterBinding prefix="h_"><ssd:ParameterValues>'
              '<ssv:ParameterSet version="1.0" name="i"><ssv:Parameters>'
              '<ssv:Parameter name="fixed"><ssv:Real value="0.002"/></ssv:Parameter>'
              '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues>'
              '</ssd:ParameterBinding></ssd:ParameterBindings>')
    system_set = ('<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
                  '<ssv:ParameterSet version="1.0" name="s"><ssv:Parameters>'
                  '<ssv:Parameter name="B.mu"><ssv:Real value="9.0"/></ssv:Parameter>'
                  '<ssv:Parameter name="A.mu"><ssv:Real value="0.5"/></ssv:Parameter>'
                  '<ssv:Parameter name="A.f"><ssv:Real value="0.125"/></ssv:Parameter>'
                  '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues>'
                  '</ssd:ParameterBinding></ssd:ParameterBindings>')
    ssd = make_system()[0]
    ssd = ssd.replace('<ssd:Connector name="x1" kind="output"/>',
                      '<ssd:Connector name="x1" kind="output"/>'
                      '<ssd:Connector name="f" kind="input"/>', 1)
    ssd = ssd.replace("</ssd:Connectors></ssd:Component>", "</ssd:Connectors>" + inline
                      + "</ssd:Component>", 1)
    ssd = ssd.replace("</ssd:Connections>", "</ssd:Connections>" + system_set)
    d = read_ssp(pack_ssp(tmp_path / "s.ssp", vdp, ssd))
    assert d.blocks["A"].parameters == {"h_fixed": [0.002], "mu": [0.5]}
    assert d.blocks["B"].parameters == {"mu": [9.0]}  # the system's wins over its own .ssv
    assert d.fixed_inputs[("A", "f")].tolist() == [0.125]
    bad = ssd.replace('name="B.mu"', 'name="mu"')
    with pytest.raises(ParameterError, match="the parameter 'mu' names no component"):
        read_ssp(pack_ssp(tmp_path / "b.ssp", vdp, bad))


def test_ssd_file_with_unit_conversion(vdp, tmp_path):
    units = ('<ssd:Units><ssc:Unit name="km"><ssc:BaseUnit m="1" factor="1000"/></ssc:Unit>'
             '<ssc:Unit name="m"><ssc:BaseUnit m="1"/></ssc:Unit></ssd:Units>')
    (tmp_path / "resources").mkdir()
    shutil.copy(vdp, tmp_path / "resources" / "vdp.fmu")
    (tmp_path / "resources" / "b.ssv").write_text(VALID_PARAMS)
    ssd = tmp_path / "two.ssd"
    ssd.write_text(make_system("", ua="km", ub="m", units=units)[0])
    d = read_ssp(ssd)
    g = d.connections[0].transform
    assert (g.factor, g.offset) == (1000.0, 0.0)
    # suppressed: a plain wire
    ssd.write_text(make_system("", ua="km", ub="m", units=units,
                           conn_attrs=' suppressUnitConversion="true"')[0])
    assert read_ssp(ssd).connections[0].transform is None


BAD = [
    (dict(extra_elements='<ssd:SignalDictionaryReference name="s"/>'), "signal dictionaries"),
    (dict(extra_elements='<ssd:Component name="C" type="application/x-ssp-package" '
                         'source="resources/vdp.fmu"/>'), "Component name='C'.*only FMU"),
    (dict(extra_elements='<ssd:Component name="C" source="resources/none.fmu"/>'),
     "none.fmu' is not in the SSP"),
    (dict(extra_elements='<ssd:Component name="C" source="/abs/c.fmu"/>'), "relative"),
    (dict(extra_elements='<ssd:Component name="C" source="resources/vdp.fmu" '
                         'implementation="ScheduledExecution"/>'), "implementation='Sched"),
    (dict(extra_elements='<ssd:Component name="C" source="../vdp.fmu"/>'),
     "'../vdp.fmu' points outside the SSP archive 'bad.ssp'"),
    (dict(connection_body='<ssc:EnumerationMappingTransformation/>'),
     "enumeration mapping transformations are not supported"),
    (dict(connection_body='<ssc:BooleanMappingTransformation><ssc:MapEntry source="yes" '
                          'target="true"/></ssc:BooleanMappingTransformation>'),
     "source='yes' is not a boolean"),
    (dict(connection_body='<ssc:LinearTransformation factor="two"/>'),
     "LinearTransformation.*factor='two' is not a number"),
    (dict(ua="km", ub="m", connection_body=""), "unit 'km' is not defined"),
    (dict(ua="s", ub="m", connection_body="", units=(
        '<ssd:Units><ssc:Unit name="s"><ssc:BaseUnit s="1"/></ssc:Unit>'
        '<ssc:Unit name="m"><ssc:BaseUnit m="1"/></ssc:Unit></ssd:Units>')),
     "different dimensions"),
    (dict(params=PARAMS), "Component name='B'.*no variable 'x00'"),
    (dict(params=VALID_PARAMS.replace('value="2.5"', 'value="fast"')),
     "ssv:Real.*'fast' is not a number"),
    (dict(params=VALID_PARAMS.replace("ssv:Real", "ssv:Binary")), "ssv:Binary.*not supported"),
    (dict(params="<oops"), "b.ssv' is not well-formed XML"),
    (dict(experiment='<ssd:DefaultExperiment startTime="1" stopTime="0"/>'),
     "DefaultExperiment.*stopTime must be after"),
]


@pytest.mark.parametrize("kw, match", BAD)
def test_every_unsupported_or_malformed_element_is_one_clear_error(vdp, tmp_path, kw, match):
    params = kw.pop("params", VALID_PARAMS)
    ssd, _ = make_system(**kw)
    with pytest.raises(ParameterError, match=match):
        read_ssp(pack_ssp(tmp_path / "bad.ssp", vdp, ssd, params))


@pytest.mark.parametrize("edit, match", [
    (lambda s: s.replace('startElement="A" ', ""),
     "startConnector 'x0' is not a connector of the system '\\(top\\)'"),
    (lambda s: s.replace('endConnector="f"', 'endConnector="mu2"'), "no variable 'mu2'"),
    (lambda s: s.replace('endElement="B"', 'endElement="Z"'), "endElement 'Z' is not an element"),
    (lambda s: s.replace('endConnector="f"', 'endConnector="x1"'),
     "endConnector 'x1' is 'output', not an input"),
    (lambda s: s.replace('name="B"', 'name="A"'), "already in the system"),
    (lambda s: s.replace("</ssd:System>", "</ssd:Sys>"), "not well-formed XML"),
    (lambda s: s.replace(' source="resources/vdp.fmu"', "", 1), "'source' is missing"),
])
def test_malformed_descriptions(vdp, tmp_path, edit, match):
    with pytest.raises(ParameterError, match=match):
        read_ssp(pack_ssp(tmp_path / "bad.ssp", vdp, edit(make_system()[0])))


def test_component_without_output_connectors_gets_every_output(vdp, tmp_path):
    ssd = make_system()[0].replace('<ssd:Connector name="x0" kind="output"><ssc:Real unit="m"/>'
                               '</ssd:Connector><ssd:Connector name="x1" kind="output"/>', "", 1)
    d = read_ssp(pack_ssp(tmp_path / "s.ssp", vdp, ssd))
    assert d.blocks["A"].port_variables["outputs"] == {"x0": ["x0"], "x1": ["x1"]}


def test_ports_are_named_as_their_connectors(vdp, tmp_path):
    """A connector's FMI name is its port's name, dots included (no renaming)."""
    ssd = make_system()[0].replace('<ssd:Connector name="x1" kind="output"/>',
                               '<ssd:Connector name="x.1" kind="output"/>', 1)
    with pytest.raises(ParameterError, match=r"Component name='A'.*no variable 'x\.1' "
                                             r"\(did you mean 'x1'\?\)"):
        read_ssp(pack_ssp(tmp_path / "s.ssp", vdp, ssd))


def test_affine_block():
    a = Affine("a", [2.0, -1.0], 0.5, size=2)
    a.u["in"] = np.array([1.0, 3.0])
    a.output(0.0)
    np.testing.assert_array_equal(a.y["out"], [2.5, -2.5])
    with pytest.raises(ShapeError, match="`factor` and `offset` must be scalars or of size 2; "
                                         "got sizes 3 and 1"):
        Affine("a", [1.0, 2.0, 3.0], size=2)
    with pytest.raises(ParameterError, match="`size` must be"):
        Affine("a", 1.0, size=0)


def test_the_engine_imports_no_component():
    """The engine imports no component (layers: automaton <- components): the SSP reader and
    writer live in components.fmi.ssp."""
    import subprocess
    import sys

    code = ("import sys, automaton; bad = [m for m in sys.modules if m.startswith('components')]"
            "; print(bad); sys.exit(1 if bad else 0)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT)
    assert run.returncode == 0, run.stdout


def test_bad_paths(vdp, tmp_path):
    with pytest.raises(ParameterError, match="does not exist"):
        read_ssp(tmp_path / "none.ssp")
    (tmp_path / "x.txt").write_text("x")
    with pytest.raises(ParameterError, match=r"must be an \.ssp archive or an \.ssd"):
        read_ssp(tmp_path / "x.txt")
    (tmp_path / "x.ssp").write_text("x")
    with pytest.raises(ParameterError, match="not a zip"):
        read_ssp(tmp_path / "x.ssp")
    with zipfile.ZipFile(tmp_path / "e.ssp", "w") as z:
        z.writestr("other.ssd", "")
    with pytest.raises(ParameterError, match="no SystemStructure.ssd"):
        read_ssp(tmp_path / "e.ssp")
    with zipfile.ZipFile(tmp_path / "t.ssp", "w") as z:
        z.writestr("SystemStructure.ssd", make_system()[0])
        z.writestr("../escape.fmu", "x")
    with pytest.raises(ParameterError, match="holds a file outside its root: '../escape.fmu'"):
        read_ssp(tmp_path / "t.ssp")
    assert not (tmp_path.parent / "escape.fmu").exists()


def test_export_then_import_gives_the_same_diagram(vdp, tmp_path):
    d = Diagram()
    d.add(FMUBlock("A", vdp, inputs={}, parameters={"mu": 0.75, "h_fixed": 5e-4}))
    d.add(FMUBlock("B", vdp, parameters={"mu": 1.0 / 3.0}))
    d.add(FMUBlock("C", vdp, outputs={"x1": "x1"}))
    d.connect("A.x0", "B.f")
    d.set_input("C.f", [0.125])
    d.default_experiment = (0.0, 1.5)
    back = read_ssp(write_ssp(d, tmp_path / "out" / "sys.ssp"))

    def shape(dg: Diagram):
        return ({n: (type(b).__name__, Path(b.path).read_bytes(), b.port_variables,
                     b.parameters) for n, b in dg.blocks.items()},
                dg.connections, {k: v.tolist() for k, v in dg.fixed_inputs.items()},
                dg.default_experiment)

    assert shape(back) == shape(d)
    np.testing.assert_array_equal(Master(back, 0.01).run(0.5)["B.x0"],
                                  Master(d, 0.01).run(0.5)["B.x0"])


def test_an_imported_system_exports_and_imports_again(vdp, tmp_path):
    first = read_ssp(pack_ssp(tmp_path / "two.ssp", vdp, make_system()[0]))
    again = read_ssp(write_ssp(first, tmp_path / "again.ssp"))
    assert again.connections == first.connections
    assert first.connections[0].transform == LinearTransform(0.5, 0.25)
    assert again.blocks["B"].parameters == first.blocks["B"].parameters
    np.testing.assert_array_equal(_run(again)["b0"], _run(first)["b0"])


def test_export_refuses_what_ssp_cannot_hold(vdp, tmp_path):
    d = Diagram([FMUBlock("A", vdp, inputs={}, outputs={"both": ["x0", "x1"]})])
    with pytest.raises(ParameterError, match=r"output port 'both' of block 'A' maps \['x0', "):
        write_ssp(d, tmp_path / "a.ssp")
    d = Diagram([FMUBlock("A", vdp, inputs={}), FMUBlock("B", vdp), Affine("g", 2.0)])
    d.connect("g.out", "B.f")
    d.set_input("g.in", [1.0])
    with pytest.raises(ParameterError, match="Affine block 'g' must be of size 1 and fed by an "
                                             "FMU block"):
        write_ssp(d, tmp_path / "a.ssp")
    d = Diagram([FMUBlock("A", vdp, inputs={}), Constant("c", 1.0)])
    with pytest.raises(ParameterError, match="block 'c' is a Constant; only FMU blocks"):
        write_ssp(d, tmp_path / "a.ssp")
    with pytest.raises(ParameterError, match=r"must end in \.ssp"):
        write_ssp(d, tmp_path / "a.zip")


def test_cli_run_ssp(vdp, tmp_path):
    ssp = pack_ssp(tmp_path / "two.ssp", vdp, make_system()[0])
    assert main(["run-ssp", str(ssp), "--step", "0.01", "--out", str(tmp_path / "o")]) == 0
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["t_reached"] == pytest.approx(2.0) and summary["stop"] == 2.0
    trace = np.load(tmp_path / "o" / "trace.npz")
    want = _run(_by_hand(vdp))
    np.testing.assert_allclose(trace["B.x0"], want["b0"], rtol=0, atol=1e-12)
    assert main(["run-ssp", str(ssp), "--step", "0.01", "--stop", "0.5", "--out",
                 str(tmp_path / "o"), "--force"]) == 0
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["stop"] == 0.5


def test_cli_run_ssp_errors(vdp, tmp_path, capsys):
    ssp = pack_ssp(tmp_path / "two.ssp", vdp, make_system()[0])
    assert main(["run-ssp", str(tmp_path / "none.ssp"), "--step", "0.01"]) == 2
    assert capsys.readouterr().err.splitlines()[0].startswith("hycosim run-ssp: error: `path`")
    nostop = pack_ssp(tmp_path / "n.ssp", vdp, make_system(experiment="")[0])
    assert main(["run-ssp", str(nostop), "--step", "0.01", "--out", str(tmp_path / "o")]) == 2
    assert "--stop" in capsys.readouterr().err.splitlines()[0]
    assert main(["run-ssp", str(ssp), "--step", "0", "--out", str(tmp_path / "o")]) == 2
    assert "`--step` must be" in capsys.readouterr().err.splitlines()[0]
