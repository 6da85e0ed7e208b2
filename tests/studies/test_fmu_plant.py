"""Swapping in a foreign FMU cannot go silently wrong: each mistake of the
scenario's [plant] mapping fails with one line that names the key to fix, and a
declared unit other than hycosim's is converted (or refused when it cannot be). The
foreign FMU is hycosim's Python plant exported with pythonfmu (other variable names,
no noise or disturbance inputs)."""

from __future__ import annotations

import re
import zipfile

import numpy as np
import pytest
from hycosim.automaton import ParameterError
from hycosim.components.quadrotor.fmu_fleet import check_fmu_units
from hycosim.studies.cli import main
from hycosim.studies.scenario import load_scenario

from tests.helpers import ROOT

STATES = ["x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "dphi", "dtheta", "dpsi"]



def _list(names):
    return "[" + ", ".join(f'"{n}"' for n in names) + "]"


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    pytest.importorskip("pythonfmu")
    from hycosim.fmus.pythonfmu_build import build_python_fmu

    return build_python_fmu(tmp_path_factory.mktemp("pyfmu"))


def _run(tmp_path, capsys, fmu, plant_keys="", extra="", duration=0.2):
    """Run a scenario on ``fmu``; return (exit code, first line of stderr)."""
    sc = tmp_path / "swap.toml"
    sc.write_text(f'name = "swap"\nduration = {duration}\n[plant]\nfmu_noise = []\n'
                  f'fmu_disturbance = []\n{plant_keys}\n{extra}\n')
    if "fmu_initial_states" not in plant_keys:
        sc.write_text(sc.read_text().replace(
            "[plant]\n", f"[plant]\nfmu_initial_states = {_list('init_' + s for s in STATES)}\n"))
    rc = main(["run", str(sc), "--plant", str(fmu), "--out", str(tmp_path / "out"),
               "--no-figures"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 0 or len(err) == 1, err  # a failure says what to fix in one line
    return rc, err[0] if err else ""


def test_a_correct_mapping_runs(tmp_path, capsys, foreign):
    assert _run(tmp_path, capsys, foreign) == (0, "")


def test_a_mass_the_fmu_does_not_have_fails_and_fmu_parameters_fixes_it(tmp_path, capsys,
                                                                          foreign):
    rc, line = _run(tmp_path, capsys, foreign, "m = 2.2")
    assert rc == 2
    assert re.match(r"hycosim run: error: scenario key `plant.m`: fed the hover thrust m g / 4 = "
                    r"5.396 N per rotor for m = 2.2 kg, the FMU accelerates vertically at "
                    r"\+0.981 m/s\^2 .* as a mass of about 2 kg would; .*`plant.fmu_parameters`",
                    line), line
    assert _run(tmp_path, capsys, foreign, "m = 2.2\nfmu_parameters = { m = 2.2 }") == (0, "")


def test_mis_ordered_fmu_states_fail(tmp_path, capsys, foreign):
    swapped = STATES[:6] + ["theta", "phi"] + STATES[8:]
    rc, line = _run(tmp_path, capsys, foreign, f"fmu_states = {_list(swapped)}")
    assert rc == 2
    assert line == ("hycosim run: error: scenario key `plant.fmu_states` and "
                    "`plant.fmu_initial_states`: the FMU does not return the initial state it "
                    "was given ('phi' reads the value set for 'theta'; 'theta' reads the value "
                    "set for 'phi'); list its variables in hycosim's state order x, y, z, vx, "
                    "vy, vz, phi, theta, psi, dphi, dtheta, dpsi in both keys.")


def test_consistently_swapped_angles_fail_on_the_axis_probe(tmp_path, capsys, foreign):
    order = STATES[:6] + ["theta", "phi", "psi", "dtheta", "dphi", "dpsi"]
    keys = (f"fmu_states = {_list(order)}\n"
            f"fmu_initial_states = {_list('init_' + s for s in order)}")
    rc, line = _run(tmp_path, capsys, foreign, keys)
    assert rc == 2
    assert re.match(r"hycosim run: error: scenario key `plant.fmu_thrusts`: a positive roll "
                    r"torque \(through the inverse mixer\) turned the FMU mostly about "
                    r"'dtheta', not 'dphi' \(\+[0-9.]+ rad/s\); list the thrust inputs in "
                    r"hycosim's rotor order", line), line


@pytest.mark.parametrize("order, axis, how", [
    (["T2", "T1", "T3", "T4"], "pitch", r"mostly about 'dphi', not 'dtheta'"),
    (["T1", "T4", "T3", "T2"], "roll", r"the wrong way about 'dphi'"),
])
def test_a_thrust_order_that_is_not_the_rotor_layout_fails(tmp_path, capsys, foreign, order,
                                                            axis, how):
    rc, line = _run(tmp_path, capsys, foreign, f"fmu_thrusts = {_list(order)}")
    assert rc == 2
    assert re.match(rf"hycosim run: error: scenario key `plant.fmu_thrusts`: a positive {axis} "
                    rf"torque \(through the inverse mixer\) turned the FMU {how}", line), line


def test_a_missing_variable_names_the_key_and_lists_the_fmus_variables(tmp_path, capsys,
                                                                        foreign):
    rc, line = _run(tmp_path, capsys, foreign, 'fmu_thrusts = ["T1", "T2", "T3", "F4"]')
    assert (rc, line) == (2, "hycosim run: error: scenario key `plant.fmu_thrusts`: the FMU "
                             "'QuadrotorPy.fmu' has no input 'F4'; its inputs: T1, T2, T3, T4.")
    rc, line = _run(tmp_path, capsys, foreign, "fmu_parameters = { mass = 2.0 }")
    assert rc == 2 and line.startswith(
        "hycosim run: error: scenario key `plant.fmu_parameters`: the FMU 'QuadrotorPy.fmu' has "
        "no parameter/input 'mass'; its parameter/inputs: T1, T2, T3, T4, m, Ixx,")
    rc, line = _run(tmp_path, capsys, foreign, 'fmu_states = ["T1"' + ', "x"' * 11 + "]")
    assert (rc, line) == (2, "hycosim run: error: scenario key `plant.fmu_states`: the FMU "
                             "'QuadrotorPy.fmu' declares 'T1' as input, not as output; its "
                             "outputs: " + ", ".join(STATES) + ".")


def test_configured_noise_or_disturbance_without_an_fmu_input_fails():
    over = {"plant.kind": "fmu", "plant.fmu_noise": []}
    with pytest.raises(ParameterError, match=r"^scenario key `plant.fmu_noise` is empty, so the "
                                             r"FMU would get no attitude noise, but "
                                             r"`disturbance.noise_sigma` = \[1.0, 1.0, 0.1\] "
                                             r"configure\(s\) it; map"):
        load_scenario("paper-noise", over)
    over = {"plant.kind": "fmu", "plant.fmu_disturbance": [],
            "disturbance.constant": [0.0, 0.2, 0.0]}
    with pytest.raises(ParameterError, match=r"`plant.fmu_disturbance` is empty.*"
                                             r"`disturbance.constant` = \[0.0, 0.2, 0.0\]"):
        load_scenario("paper-nominal", over)
    load_scenario("paper-nominal", {"plant.kind": "fmu", "plant.fmu_noise": []})  # no noise: ok
    with pytest.raises(ParameterError, match=r"`plant.fmu_states` must list 12 FMU variable "
                                             r"names; got \['x'\]"):
        load_scenario("paper-nominal", {"plant.kind": "fmu", "plant.fmu_states": ["x"]})
    with pytest.raises(ParameterError, match=r"`plant.fmu_parameters.m` must be a number; got "
                                             r"'2'"):
        load_scenario("paper-nominal", {"plant.fmu_parameters": {"m": "2"}})


def _with_unit(src, dst, var, unit):
    """A copy of the FMU ``src`` whose modelDescription declares ``unit`` for ``var``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                xml, n = re.subn(rf'(name="{var}".*?unit=")[^"]*(")', rf"\g<1>{unit}\g<2>",
                                 data.decode(), count=1, flags=re.S)
                assert n == 1
                data = xml.encode()
            zout.writestr(item, data)
    return dst


def test_declared_units_convert_when_their_dimensions_agree_and_are_refused_otherwise(
        tmp_path, capsys):
    from hycosim.components.fmi.block import read_description
    from hycosim.fmus.build import build_fmu

    own = build_fmu(2, tmp_path)
    md = read_description(own)
    assert check_fmu_units(md, {"k": ("states", STATES), "p": ("parameters", ["m", "Ixx"])}) == {}
    # 'deg' without a BaseUnit (our FMUs write bare <Unit name=.../>) is known by name
    deg = _with_unit(own, tmp_path / "deg.fmu", "theta", "deg")
    assert check_fmu_units(read_description(deg), {"k": ("states", STATES)}) == {
        "theta": (np.pi / 180, 0.0)}
    # Other spellings of the same unit are the same unit.
    g = _with_unit(own, tmp_path / "g.fmu", "g", "m/s^2")
    assert check_fmu_units(read_description(g), {"p": ("parameters", ["g"])}) == {}
    # A length where an angle is expected, and a unit nobody defines: refused, one line.
    for unit, why in (("m", "'m' is m and 'rad' is rad: no conversion exists"),
                      ("furlong", "'furlong' has no BaseUnit in the FMU's UnitDefinitions and "
                                  "is none of the units known by name")):
        bad = _with_unit(own, tmp_path / f"{unit}.fmu", "theta", unit)
        rc = main(["run", "paper-nominal", "--plant", str(bad), "--duration", "0.05",
                   "--out", str(tmp_path / unit), "--no-figures"])
        err = capsys.readouterr().err.splitlines()
        assert rc == 2 and len(err) == 1, err
        assert err[0].startswith(f"hycosim run: error: scenario key `plant.fmu_states`: the FMU "
                                 f"'{unit}.fmu' declares unit {unit!r} for 'theta', where "
                                 f"hycosim exchanges 'rad', and {why}"), err[0]
        assert "FMUFleet's `units={'theta': 'rad'}` overrides it" in err[0]
        assert not (tmp_path / unit).exists()  # refused before anything was written
    # a wrong declaration is overridden by `units=`
    bad = read_description(tmp_path / "m.fmu")
    assert check_fmu_units(bad, {"k": ("states", STATES)}, units={"theta": "rad"}) == {}
    with pytest.raises(ParameterError, match=r"^k: the FMU is given unit 'rad/s' for 'theta', "
                                             r"where hycosim exchanges 'rad', and 'rad/s' is s-1 "
                                             r"rad and 'rad' is rad"):
        check_fmu_units(md, {"k": ("states", STATES)}, units={"theta": "rad/s"})


def _deg_fmu(tmp_path):
    """The quadrotor FMU exchanging angles in deg and rates in deg/s, declared so with
    BaseUnits in its UnitDefinitions (tests/fmu_sources/quadrotor_deg.py; pythonfmu writes
    no units, so they are added to its modelDescription here)."""
    from pathlib import Path

    from pythonfmu.builder import FmuBuilder

    src = ROOT / "tests" / "fmu_sources" / "quadrotor_deg.py"
    raw = Path(FmuBuilder.build_FMU(src, dest=tmp_path / "raw"))
    rad = f"{np.pi / 180!r}"
    defs = (f'<UnitDefinitions><Unit name="deg"><BaseUnit rad="1" factor="{rad}"/></Unit>'
            f'<Unit name="deg/s"><BaseUnit rad="1" s="-1" factor="{rad}"/></Unit>'
            f'</UnitDefinitions>')
    dst = tmp_path / "QuadrotorDeg.fmu"
    with zipfile.ZipFile(raw) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                xml = re.sub(r"(<CoSimulation[^>]*/>)", rf"\g<1>{defs}", data.decode(), count=1)
                for s, unit in zip(STATES[6:], ["deg"] * 3 + ["deg/s"] * 3, strict=True):
                    for name in (s, f"init_{s}"):
                        xml, n = re.subn(rf'(name="{name}"[^>]*>\s*<Real)', rf'\g<1> unit="{unit}"',
                                         xml, count=1)
                        assert n == 1, name
                data = xml.encode()
            zout.writestr(item, data)
    return dst


def test_an_fmu_in_degrees_flies_as_the_radian_fmu(tmp_path, capsys, foreign):
    """The same plant exchanging deg and deg/s (declared with BaseUnits): the closed loop
    matches the radian FMU's to 1e-9 (the conversions round, nothing else differs), and the
    FMU really exchanges degrees."""
    from hycosim.automaton import Trace

    deg = _deg_fmu(tmp_path)
    runs = {}
    sc = tmp_path / "swap.toml"
    sc.write_text(f'name = "swap"\nduration = 1.0\n[plant]\nfmu_noise = []\n'
                  f'fmu_disturbance = []\n'
                  f'fmu_initial_states = {_list("init_" + s for s in STATES)}\n')
    for fmu, layout in ((foreign, "fleet"), (deg, "fleet"), (deg, "agents")):
        out = tmp_path / f"{fmu.stem}-{layout}"
        assert main(["run", str(sc), "--plant", str(fmu), "--out", str(out), "--no-figures",
                     "--layout", layout]) == 0, capsys.readouterr().err
        runs[out.name] = Trace.load_npz(out / "trace.npz")["state"]
    a = runs["QuadrotorPy-fleet"]
    assert np.abs(a[:, :, 6:]).max() > 1e-3  # the angles move: the test can see a factor
    for b in (runs["QuadrotorDeg-fleet"], runs["QuadrotorDeg-agents"]):  # both port layouts
        assert np.allclose(a, b, rtol=0, atol=1e-9), np.abs(a - b).max()
    # the FMU really exchanges degrees: its declared BaseUnits give the factors, and its raw
    # output is the angle it was given in deg
    from hycosim.components.fmi.block import FMUBlock, read_description

    conv = check_fmu_units(read_description(deg), {"k": ("states", STATES)})
    assert conv == {s: (np.pi / 180, 0.0) for s in STATES[6:]}
    blk = FMUBlock("q", deg, outputs={"state": STATES}, parameters={"init_theta": 5.0})
    blk.initialize(0.0)
    blk.output(0.0)
    assert blk.y["state"][7] == 5.0
    blk.close()


def test_the_hover_check_passes_for_our_fmu_to_round_off(tmp_path):
    from hycosim.components.fmi.block import FMUBlock
    from hycosim.components.quadrotor.fmu_fleet import _hover_state
    from hycosim.components.quadrotor.plant import QuadrotorParams
    from hycosim.fmus.build import build_fmu

    b = FMUBlock("q", build_fmu(3, tmp_path), inputs={"thrusts": ["T1", "T2", "T3", "T4"]},
                 outputs={"state": STATES},
                 parameters=dict(zip([s + "0" for s in STATES], _hover_state(), strict=True)))
    P = QuadrotorParams()
    b.initialize(0.0)
    b.u["thrusts"] = np.full(4, P.m * P.g / 4)
    for k in range(50):
        b.do_step(k * 0.01, 0.01)
    b.output(0.5)
    b.close()
    assert np.max(np.abs(b.y["state"] - _hover_state())) < 1e-12
