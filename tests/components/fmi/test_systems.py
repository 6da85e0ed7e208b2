"""Systems of FMUs as the peer masters run them (issue 33, D28): initialisation across
the connections, checked against an fmpy master written here and the monolithic
solution of the same equations.

The FMUs are ``mass`` and ``coupling`` of fmus/models.py (our C, FMI 2.0 and 3.0): a
dual-mass oscillator split in two, exchanging force and motion. ``mass`` is mass 1 on a
wall spring driven by the force ``F``; its initial position is calculated in
initialisation (``x_start``, or with ``steady`` = 1 the rest position ``F / k`` under the
connected force). ``coupling`` is the spring-damper ``F = c (x2 - x1) + dc (v2 - v1)`` and
mass 2. Their inputs' start values (``F`` = 100 N, ``x1`` = ``v1`` = 0) differ from the
connected values, so FMUs that leave initialisation alone start wrong.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hycosim.automaton import Diagram, Master, ParameterError, SimulationError, Table
from hycosim.components.fmi import FMUBlock
from scipy.integrate import solve_ivp

#: the models' parameters (fmus/models.py)
MASS = {"m": 1.0, "k": 10.0, "d": 0.2, "x_start": 0.5, "v_start": 0.0}
COUPLING = {"c": 5.0, "dc": 0.5, "m2": 2.0, "k2": 5.0, "d2": 0.1, "x2": 2.0, "v2": 0.0}
H_FIXED = 1e-4


@pytest.fixture(scope="module")
def fmus(fmu_model):
    return {(n, v): fmu_model(n, v) for n in ("mass", "coupling") for v in (2, 3)}


def monolithic_start(steady: bool, c: float = COUPLING["c"]) -> dict[str, float]:
    """The initial values of the one-model dual-mass oscillator: x1 from x_start, or at
    rest under the coupling's force, k x1 = c (x2 - x1) + dc (v2 - v1) with v1 = 0."""
    k, x2, v2, dc = MASS["k"], COUPLING["x2"], COUPLING["v2"], COUPLING["dc"]
    if steady:
        x1, v1 = (c * x2 + dc * v2) / (k + c), 0.0
    else:
        x1, v1 = MASS["x_start"], MASS["v_start"]
    f = c * (x2 - x1) + dc * (v2 - v1)
    return {"x1": x1, "v1": v1, "x2": x2, "v2": v2, "F": f,
            "a1": (f - k * x1 - MASS["d"] * v1) / MASS["m"]}


def monolithic(t_end: float, start: dict[str, float], rtol: float = 1e-12) -> np.ndarray:
    """x1, v1, x2, v2 of the one-model oscillator at ``t_end`` (scipy, tight tolerance)."""
    m, k, d = MASS["m"], MASS["k"], MASS["d"]
    c, dc, m2, k2, d2 = (COUPLING[n] for n in ("c", "dc", "m2", "k2", "d2"))

    def f(t, s):
        x1, v1, x2, v2 = s
        force = c * (x2 - x1) + dc * (v2 - v1)
        return [v1, (force - k * x1 - d * v1) / m, v2, (-force - k2 * x2 - d2 * v2) / m2]

    s0 = [start[n] for n in ("x1", "v1", "x2", "v2")]
    return solve_ivp(f, (0.0, t_end), s0, method="DOP853", rtol=rtol, atol=1e-13).y[:, -1]


def fmpy_open(paths: dict, params: dict | None = None, fmi: int = 2) -> tuple[dict, dict]:
    """fmpy instances of the FMUs ``paths`` (name -> file) in initialisation mode, the
    ``params`` ('name.variable' -> a real value) set before it; ``(fmus, value refs)``."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    f, vr = {}, {}
    for name, path in paths.items():
        md = read_model_description(str(path))
        vr[name] = {v.name: v.valueReference for v in md.modelVariables}
        cls = FMU2Slave if fmi == 2 else FMU3Slave
        f[name] = cls(guid=md.guid, unzipDirectory=extract(str(path)), instanceName=name,
                      modelIdentifier=md.coSimulation.modelIdentifier)
        f[name].instantiate()
        if fmi == 2:
            f[name].setupExperiment(startTime=0.0)
        for key, value in (params or {}).items():
            block, _, var = key.partition(".")
            if block == name:
                f[name].setReal([vr[name][var]], [value]) if fmi == 2 else \
                    f[name].setFloat64([vr[name][var]], [value])
        f[name].enterInitializationMode()
    return f, vr


def fmpy_master(fmus, steps: int, h: float, params: dict, connected: bool = True,
                fmi: int = 2) -> dict[str, np.ndarray]:
    """The two FMUs on fmpy alone: initialisation with the connected inputs iterated to a
    fixed point (mass -> coupling -> mass, as FMI describes), then Gauss-Seidel steps:
    mass's outputs, coupling's inputs and output, mass's input, both step."""
    f, vr = fmpy_open({n: fmus[(n, fmi)] for n in ("mass", "coupling")}, params, fmi)
    get = {n: (f[n].getReal if fmi == 2 else f[n].getFloat64) for n in f}
    put = {n: (f[n].setReal if fmi == 2 else f[n].setFloat64) for n in f}
    m, c = vr["mass"], vr["coupling"]

    def exchange():
        x, v = get["mass"]([m["x"], m["v"]])
        put["coupling"]([c["x1"], c["v1"]], [x, v])
        (force,) = get["coupling"]([c["F"]])
        put["mass"]([m["F"]], [force])
        return np.array([x, v, force])

    if connected:
        last = exchange()
        for _ in range(200):
            now = exchange()
            if np.max(np.abs(now - last)) <= 1e-14 * (1 + np.max(np.abs(now))):
                break
            last = now
        else:
            raise AssertionError("the fmpy master's initialisation did not converge")
    for b in f.values():
        b.exitInitializationMode()
    rec = {k: np.empty(steps + 1) for k in ("x1", "v1", "x2", "v2", "F")}
    for k in range(steps + 1):
        x, v = get["mass"]([m["x"], m["v"]])
        put["coupling"]([c["x1"], c["v1"]], [x, v])
        force, x2, v2 = get["coupling"]([c["F"], c["x2"], c["v2"]])
        for key, val in zip(("x1", "v1", "x2", "v2", "F"), (x, v, x2, v2, force),
                            strict=True):
            rec[key][k] = val
        if k == steps:
            break
        put["mass"]([m["F"]], [force])
        for b in f.values():
            b.doStep(k * h, h)
    for b in f.values():
        b.terminate()
        b.freeInstance()
    return rec


def two_masses(fmus, fmi: int = 2, params: dict | None = None, *,
               all_outputs: bool = False) -> Diagram:
    """mass.x, mass.v -> coupling.x1, coupling.v1 and coupling.F -> mass.F; with
    ``all_outputs`` mass also shows its acceleration ``a``, which depends directly on F
    (the blocks then form an algebraic loop)."""
    params = params or {}
    mass_p = {k.split(".", 1)[1]: v for k, v in params.items() if k.startswith("mass.")}
    coup_p = {k.split(".", 1)[1]: v for k, v in params.items() if k.startswith("coupling.")}
    outs = None if all_outputs else {"x": "x", "v": "v"}
    d = Diagram([FMUBlock("mass", fmus[("mass", fmi)], parameters=mass_p, outputs=outs),
                 FMUBlock("coupling", fmus[("coupling", fmi)], parameters=coup_p)])
    d.connect("mass.x", "coupling.x1")
    d.connect("mass.v", "coupling.v1")
    d.connect("coupling.F", "mass.F")
    return d


def _got(trace) -> dict[str, np.ndarray]:
    return {"x1": trace["mass.x"][:, 0], "v1": trace["mass.v"][:, 0],
            "x2": trace["coupling.x2"][:, 0], "v2": trace["coupling.v2"][:, 0],
            "F": trace["coupling.F"][:, 0]}


@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize("steady", [False, True])
def test_initialisation_across_connections_equals_the_monolithic_start(fmus, fmi, steady):
    params = {"mass.steady": float(steady)}
    h, steps = 1e-3, 100
    tr = Master(two_masses(fmus, fmi, params), h).run(steps * h)
    want = monolithic_start(steady)
    got = _got(tr)
    # exact where the loop settles in two exchanges; with steady = 1 to the loop's
    # tolerance (1e-10 relative to the exchanged values, F = 100 N at first)
    for key in ("x1", "v1", "x2", "v2", "F"):
        assert got[key][0] == pytest.approx(want[key], abs=1e-8 if steady else 1e-15), key
    # the same numbers as a plain fmpy master that initialises across the connections
    # (exactly where the loop settles in two exchanges; with steady = 1 the iterations
    # stop at each master's own tolerance)
    ref = fmpy_master(fmus, steps, h, params, fmi=fmi)
    assert max(float(np.max(np.abs(got[k] - ref[k]))) for k in ref) <= (1e-9 if steady
                                                                         else 0.0)
    # and the trajectory is the monolithic one up to the FMUs' Euler error (h_fixed)
    mono = monolithic(steps * h, want)
    end = np.array([got[k][-1] for k in ("x1", "v1", "x2", "v2")])
    assert np.max(np.abs(end - mono)) < 2e-3
    meta = tr.meta["initialization"]
    assert meta["mode"] == "connected" and meta["converged"]
    assert meta["loops"][0]["blocks"] == ["mass", "coupling"]
    assert meta["loops"][0]["residual"] <= 1e-10


def test_initialisation_at_start_values_starts_wrong(fmus):
    """Each FMU alone (the old behaviour, ``initialization='start'``): mass 1 starts at
    rest under its input's start value F = 100 N, x1 = 10 m, far from the monolithic
    x1 = 0.667 m, and so does the run."""
    h, steps = 1e-3, 100
    params = {"mass.steady": 1.0}
    tr = Master(two_masses(fmus, 2, params), h, initialization="start").run(steps * h)
    got = _got(tr)
    want = monolithic_start(True)
    ref = fmpy_master(fmus, steps, h, params, connected=False)
    assert max(float(np.max(np.abs(got[k] - ref[k]))) for k in ref) == 0.0
    assert got["x1"][0] == pytest.approx(100.0 / MASS["k"], abs=1e-12)
    mono = monolithic(steps * h, want)
    end = np.array([got[k][-1] for k in ("x1", "v1", "x2", "v2")])
    assert np.max(np.abs(end - mono)) > 0.05
    assert tr.meta["initialization"] == {"mode": "start"}


def test_an_initial_loop_that_does_not_contract_is_solved_by_newton(fmus):
    """With c = 20 N/m > k the fixed point x1 = F / k diverges (factor c / k = 2):
    Newton on the loop's residual finds the monolithic start."""
    params = {"mass.steady": 1.0, "coupling.c": 20.0}
    tr = Master(two_masses(fmus, 2, params), 1e-3).run(1e-3)
    want = monolithic_start(True, c=20.0)
    assert tr["mass.x"][0, 0] == pytest.approx(want["x1"], abs=1e-12)
    assert tr["coupling.F"][0, 0] == pytest.approx(want["F"], abs=1e-10)
    loop = tr.meta["initialization"]["loops"][0]
    assert loop["method"] == "newton" and loop["residual"] <= 1e-10


def test_an_initial_loop_without_a_solution_is_refused_in_one_line(fmus):
    """c = -k: k x1 = c (x2 - x1) has no solution for x2 = 2."""
    params = {"mass.steady": 1.0, "coupling.c": -10.0}
    with pytest.raises(SimulationError, match=r"^the algebraic loop mass -> coupling -> mass "
                                              r"did not converge at t = 0 s: residual .* "
                                              r"Newton iterations \(tolerance 1e-10\); "
                                              r"(its Jacobian is singular|the iterates "
                                              r"diverge)\.$"):
        Master(two_masses(fmus, 2, params), 1e-3, loop_max_iter=10).run(1e-3)


def test_initialization_options_are_checked(fmus):
    d = two_masses(fmus)
    with pytest.raises(ParameterError, match=r"`initialization` must be one of \('connected', "
                                             r"'start'\); got 'conected' \(did you mean "
                                             r"'connected'\?\)"):
        Master(d, 1e-3, initialization="conected")
    with pytest.raises(ParameterError, match=r"`loop_relax` must be in \(0, 1\]; got 1.5"):
        Master(d, 1e-3, loop_relax=1.5)
    with pytest.raises(ParameterError, match=r"`loop_tol` must be a positive"):
        Master(d, 1e-3, loop_tol=0.0)


# -- a PI loop driven by a CSV table with steps --------------------------------------------
SETPOINTS = """time,w
0.0,0.0
0.2,0.0
0.2,1.0
0.6,1.0
0.6,-0.5
1.0,-0.5
"""
KP, KI = 8.0, 20.0


def _crane(fmu_model):
    return fmu_model("crane", 2)


def fmpy_pi(crane, steps: int, h: float) -> dict[str, np.ndarray]:
    """The PI loop on fmpy alone, the set-point's steps written by hand: w = 0 before
    0.2 s, 1 from 0.2 s, -0.5 from 0.6 s; e = w - body.x; u = KP e + KI z with
    z' = e held over the step (exact: z += h e)."""
    fs, vrs = fmpy_open({"crane": crane})
    f, vr = fs["crane"], vrs["crane"]
    f.exitInitializationMode()
    z = 0.0
    rec = {"x": np.empty(steps + 1), "u": np.empty(steps + 1), "w": np.empty(steps + 1)}
    for k in range(steps + 1):
        t = k * h
        w = 0.0 if t < 0.2 - 1e-12 else 1.0 if t < 0.6 - 1e-12 else -0.5
        (x,) = f.getReal([vr["body.x"]])
        e = w - x
        u = KP * e + KI * z
        rec["x"][k], rec["u"][k], rec["w"][k] = x, u, w
        if k == steps:
            break
        f.setReal([vr["f.u[1]"]], [u])
        f.doStep(t, h)
        z += h * e
    f.terminate()
    f.freeInstance()
    return rec


def test_a_pi_loop_driven_by_a_csv_with_repeated_times(tmp_path, fmu_model):
    from hycosim.automaton import StateSpace, Sum

    crane = _crane(fmu_model)
    path = tmp_path / "setpoints.csv"
    path.write_text(SETPOINTS)
    d = Diagram([Table.from_csv("sp", path, ["w"], kind="hold"), Sum("e", 1, "+-"),
                 StateSpace("pi", A=[[0.0]], B=[[1.0]], C=[[KI]], D=[[KP]]),
                 FMUBlock("crane", crane, outputs={"body.x": "body.x"})])
    d.connect("sp.w", "e.in0")
    d.connect("crane.body.x", "e.in1")
    d.connect("e.out", "pi.in")
    d.connect("pi.out", "crane.f.u[1]")
    h, steps = 1e-3, 1000
    tr = Master(d, h).run(steps * h)
    want = fmpy_pi(crane, steps, h)
    assert np.array_equal(tr["sp.w"][:, 0], want["w"])  # the steps at 0.2 s and 0.6 s
    assert np.max(np.abs(tr["crane.body.x"][:, 0] - want["x"])) < 1e-12
    assert np.max(np.abs(tr["pi.out"][:, 0] - want["u"])) < 1e-10
    assert np.ptp(want["x"]) > 0.2  # it moves with the set-point


def test_a_table_round_trips_through_ssp_as_a_component_of_its_own(tmp_path,
                                                                   fmu_model):
    from hycosim.components.fmi import read_ssp, write_ssp

    crane = _crane(fmu_model)
    table = Table("force", [0.0, 0.1, 0.1, 0.25, 0.25], [[0.0, 1.0], [0.0, 1.0], [2.0, 1.0],
                                                       [2.0, -1.0], [-1.0, 0.5]],
                  kind="hold", extrapolation="periodic", names=["f", "g"])
    d = Diagram([table, FMUBlock("crane", crane)])
    d.connect("force.f", "crane.f.u[1]")
    d.connect("force.g", "crane.f.u[2]")
    path = write_ssp(d, tmp_path / "table.ssp")
    back = read_ssp(path)
    t = back.blocks["force"]
    assert isinstance(t, Table) and t.names == ["f", "g"]
    assert np.array_equal(t.times, table.times) and np.array_equal(t.values, table.values)
    assert (t.kind, t.extrapolation) == ("hold", "periodic")
    assert sorted(str(c) for c in back.connections) == sorted(str(c) for c in d.connections)
    a = Master(d, 1e-3).run(0.6)
    b = Master(back, 1e-3).run(0.6)
    for key in ("crane.body.x", "force.f"):
        assert np.array_equal(a[key], b[key]), key
    assert np.ptp(a["force.f"]) == 3.0  # the steps and the period (0.25 s) are in the run
    # a table whose columns have no names, or a wire from its vector port, cannot be written
    unnamed = Diagram([Table("force", [0.0, 1.0], [0.0, 1.0]), FMUBlock("crane", crane)])
    unnamed.connect("force.out", "crane.f.u[1]")
    with pytest.raises(ParameterError, match=r"table 'force' has no column names"):
        write_ssp(unnamed, tmp_path / "bad.ssp")
    vector = Diagram([Table("force", [0.0, 1.0], [0.0, 1.0], names=["f"]),
                      FMUBlock("crane", crane)])
    vector.connect("force.out", "crane.f.u[1]")
    with pytest.raises(ParameterError, match=r"leaves table 'force' by its vector port; "
                                             r"connect its columns by name \(\['f'\]\)"):
        write_ssp(vector, tmp_path / "bad.ssp")


def _table_ssd(tmp_path, connectors: str, extra: str = "", connection: str = "") -> str:
    (tmp_path / "sp.csv").write_text("time,w,z\n0,1,2\n1,1,2\n1,3,4\n")
    ns = ('xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
          'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
          'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"')
    path = tmp_path / "t.ssd"
    path.write_text(f"""<?xml version="1.0"?>
<ssd:SystemStructureDescription {ns} version="1.0" name="t">
  <ssd:System name="t"><ssd:Elements>
    <ssd:Component name="sp" source="sp.csv"><ssd:Connectors>{connectors}</ssd:Connectors>
      {extra}</ssd:Component>
  </ssd:Elements><ssd:Connections>{connection}</ssd:Connections></ssd:System>
</ssd:SystemStructureDescription>""")
    return str(path)


def test_a_csv_table_component_is_read_by_its_connectors(tmp_path):
    from hycosim.components.fmi import read_ssp

    d = read_ssp(_table_ssd(tmp_path, '<ssd:Connector name="z" kind="output"/>'))
    t = d.blocks["sp"]
    assert t.names == ["z"] and (t.kind, t.extrapolation) == ("linear", "hold")
    t.output(1.0)
    assert t.y["z"].tolist() == [4.0]
    assert read_ssp(_table_ssd(tmp_path, "")).blocks["sp"].names == ["w", "z"]
    with pytest.raises(ParameterError, match=r"a table component has output connectors only; "
                                             r"got \['w'\]"):
        read_ssp(_table_ssd(tmp_path, '<ssd:Connector name="w" kind="input"/>'))
    binding = ('<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
               '<ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>'
               '<ssv:Parameter name="w"><ssv:Real value="1"/></ssv:Parameter>'
               '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues>'
               '</ssd:ParameterBinding></ssd:ParameterBindings>')
    with pytest.raises(ParameterError, match=r"a table component takes no parameter bindings"):
        read_ssp(_table_ssd(tmp_path, "", binding))
    with pytest.raises(ParameterError, match=r"has no column 'q'"):
        read_ssp(_table_ssd(tmp_path, '<ssd:Connector name="q" kind="output"/>'))
    loop = ('<ssd:Connection startElement="sp" startConnector="w" endElement="sp" '
            'endConnector="z"/>')
    with pytest.raises(ParameterError, match=r"endConnector 'z' is 'output', not an input"):
        read_ssp(_table_ssd(tmp_path, '<ssd:Connector name="w" kind="output"/>'
                                      '<ssd:Connector name="z" kind="output"/>',
                            connection=loop))


# -- any FMU variable recorded --------------------------------------------------------------
def test_any_fmu_variable_is_recorded_under_its_fmi_name(fmus, tmp_path):
    """Locals (the derivatives), parameters and a calculated parameter beside the
    outputs, read once per recorded sample: equal to what the fmpy master reads."""
    h, steps = 1e-3, 50
    record = ["mass.x", "mass.der(v)", "mass.k", "mass.omega", "coupling.der(x2)",
              "coupling.F"]
    tr = Master(two_masses(fmus), h, record=record, record_every=5).run(steps * h)
    assert list(tr.signals) == record and tr["mass.omega"].shape == (11, 1)
    ref = fmpy_master(fmus, steps, h, {})
    k = np.arange(0, steps + 1, 5)
    assert np.array_equal(tr["mass.x"][:, 0], ref["x1"][k])
    # der(v) at a sample: mass (no feedthrough) is read before this point's force is set,
    # so it holds the force of the last exchange (at t0 the one set in initialisation)
    force = np.concatenate([ref["F"][:1], ref["F"][:-1]])
    a = (force - MASS["k"] * ref["x1"] - MASS["d"] * ref["v1"]) / MASS["m"]
    assert np.max(np.abs(tr["mass.der(v)"][:, 0] - a[k])) < 1e-12
    assert np.array_equal(tr["coupling.der(x2)"][:, 0], ref["v2"][k])
    assert np.all(tr["mass.k"] == MASS["k"])
    assert np.all(tr["mass.omega"] == np.sqrt(MASS["k"] / MASS["m"]))
    with pytest.raises(ParameterError, match=r"`record`: the FMU 'mass-fmi2\.fmu' has no "
                                             r"variable 'omgea' \(did you mean 'omega'\?\)"):
        Master(two_masses(fmus), h, record=["mass.omgea"])


def test_run_ssp_records_fmu_variables(fmus, tmp_path):
    from hycosim.components.fmi import write_ssp
    from hycosim.studies.cli import main

    path = write_ssp(two_masses(fmus), tmp_path / "dmo.ssp", default_experiment=(0.0, 0.01))
    assert main(["run-ssp", str(path), "--step", "1e-3", "--record", "mass.omega",
                 "--record", "mass.der(v)", "--out", str(tmp_path / "o")]) == 0
    tr = np.load(tmp_path / "o" / "trace.npz")
    assert "mass.der(v)" in tr.files and "coupling.F" in tr.files
    assert np.all(tr["mass.omega"] == np.sqrt(MASS["k"] / MASS["m"]))


# -- algebraic loops solved at every communication point -----------------------------------
CRANE_H = 1e-4  # the crane's Euler step, below every communication step used here


def _crane_ctrl(fmu_model):
    return {n: fmu_model(n, 2) for n in ("crane", "ctrl")}


def _loop_diagram(paths) -> Diagram:
    d = Diagram([FMUBlock("crane", paths["crane"], parameters={"'h fixed'": CRANE_H}),
                 FMUBlock("ctrl", paths["ctrl"])])
    d.connect("crane.sensor.y[1]", "ctrl.meas.y[1]")
    d.connect("crane.sensor.y[2]", "ctrl.meas.y[2]")
    d.connect("ctrl.act.f", "crane.f.u[1]")
    return d


def fmpy_iterating(paths, steps: int, h: float) -> dict[str, np.ndarray]:
    """The crane-ctrl loop on fmpy alone, iterated at every communication point (and in
    initialisation) until the exchanged values stop changing, then both FMUs step."""
    f, vr = fmpy_open(paths, {"crane.'h fixed'": CRANE_H})
    c, k = vr["crane"], vr["ctrl"]

    def solve():
        last = None
        for _ in range(200):
            y1, y2, x = f["crane"].getReal([c["sensor.y[1]"], c["sensor.y[2]"], c["body.x"]])
            f["ctrl"].setReal([k["meas.y[1]"], k["meas.y[2]"]], [y1, y2])
            (u,) = f["ctrl"].getReal([k["act.f"]])
            f["crane"].setReal([c["f.u[1]"]], [u])
            now = np.array([y1, y2, u])
            if last is not None and np.max(np.abs(now - last)) <= 1e-15 * (1 + np.max(
                    np.abs(now))):
                return x, u
            last = now
        raise AssertionError("the fmpy master's loop did not converge")

    solve()
    for b in f.values():
        b.exitInitializationMode()
    rec = {"x": np.empty(steps + 1), "u": np.empty(steps + 1)}
    for j in range(steps + 1):
        rec["x"][j], rec["u"][j] = solve()
        if j == steps:
            break
        for b in f.values():
            b.doStep(j * h, h)
    for b in f.values():
        b.terminate()
        b.freeInstance()
    return rec


def test_the_crane_loop_solved_by_iteration_equals_an_iterating_fmpy_master(fmu_model):
    paths = _crane_ctrl(fmu_model)
    h, steps = 1e-3, 400
    tr = Master(_loop_diagram(paths), h, scheme="iterate").run(steps * h)
    want = fmpy_iterating(paths, steps, h)
    assert np.max(np.abs(tr["crane.body.x"][:, 0] - want["x"])) < 1e-9
    assert np.max(np.abs(tr["ctrl.act.f"][:, 0] - want["u"])) < 1e-8
    assert np.ptp(want["x"]) > 0.05
    (loop,) = tr.meta["loops"]
    assert loop["blocks"] == ["crane", "ctrl"] and loop["solves"] == steps + 1
    assert loop["max_iterations"] <= 30 and loop["max_residual"] <= 1e-10
    # after the first Newton solve, chord steps on its Jacobian: one per point (linear)
    assert sum(loop["methods"].values()) == steps + 1 and loop["methods"]["newton"] >= steps


def test_jacobi_differs_from_the_solved_loop_by_a_delay_error_that_shrinks_with_the_step(
        fmu_model):
    """Jacobi breaks the loop with the last point's values: its error against the solved
    loop is first order in the step (halving the step halves it)."""
    paths = _crane_ctrl(fmu_model)
    t_end, errors = 0.4, []
    for h in (4e-3, 2e-3, 1e-3):
        steps = round(t_end / h)
        solved = Master(_loop_diagram(paths), h, scheme="iterate").run(t_end)
        jacobi = Master(_loop_diagram(paths), h, scheme="jacobi").run(t_end)
        assert len(solved.t) == steps + 1
        errors.append(float(np.max(np.abs(solved["crane.body.x"] - jacobi["crane.body.x"]))))
    assert errors[0] > 1e-4  # the delay is visible
    for coarse, fine in zip(errors, errors[1:], strict=False):
        assert 1.6 < coarse / fine < 2.5, errors


def test_a_loop_of_our_own_blocks_is_solved_exactly():
    """x = 0.5 x + 1 at every point: x = 2 (Gauss-Seidel refuses the loop)."""
    from hycosim.automaton import Constant, Gain, Sum

    d = Diagram([Constant("c", [1.0]), Sum("s", 1, "++"), Gain("g", 0.5, size=1)])
    d.connect("c.out", "s.in0")
    d.connect("s.out", "g.in")
    d.connect("g.out", "s.in1")
    tr = Master(d, 0.1, scheme="iterate").run(0.3)
    assert np.allclose(tr["s.out"][:, 0], 2.0, rtol=0, atol=1e-9)
    # a gain of 2 diverges under the fixed point: Newton solves the linear loop at once
    d.blocks["g"].K = np.array(2.0)
    tr = Master(d, 0.1, scheme="iterate").run(0.3)
    assert np.allclose(tr["s.out"][:, 0], -1.0, rtol=0, atol=1e-9)
    loop = tr.meta["loops"][0]
    assert loop["solves"] == 4 and loop["methods"]["newton"] >= 1


def test_a_loop_that_does_not_converge_stops_the_run_naming_it(fmu_model):
    """gain.k[1] D = -1: u (1 + k1 D) = ... has no solution."""
    paths = _crane_ctrl(fmu_model)
    d = _loop_diagram(paths)
    d.blocks["ctrl"].parameters["gain.k[1]"] = [-10.0]
    with pytest.raises(SimulationError, match=r"^the algebraic loop crane -> ctrl -> crane did "
                                              r"not converge at t = 0 s: .*(singular|diverge)"
                                              r"\.$") as err:
        Master(d, 1e-3, scheme="iterate", initialization="start").run(0.01)
    assert err.value.trace is not None


# -- strongly coupled model exchange -----------------------------------------------------
def _strong(fmus, rtol: float, method: str = "BDF", coupling: str = "strong"):
    from hycosim.automaton import Subsystem
    from hycosim.components.fmi import FMUModelExchangeBlock

    inner = Diagram([FMUModelExchangeBlock("mass", fmus[("mass", 2)]),
                     FMUModelExchangeBlock("coupling", fmus[("coupling", 2)])])
    inner.connect("mass.x", "coupling.x1")
    inner.connect("mass.v", "coupling.v1")
    inner.connect("coupling.F", "mass.F")
    return Subsystem("dmo", inner, inputs={}, step=0.05, coupling=coupling, method=method,
                     rtol=rtol, atol=rtol * 1e-2,
                     outputs={"x1": "mass.x", "v1": "mass.v", "x2": "coupling.x2",
                              "v2": "coupling.v2", "a1": "mass.a"})


def test_strongly_coupled_model_exchange_converges_to_the_monolithic_solution(fmus):
    """One BDF solver over both FMUs' states, the connections (an algebraic loop at block
    level: mass.a depends on F) evaluated at every right-hand side: the error against the
    monolithic model shrinks with the tolerance."""
    t_end = 2.0
    want = monolithic(t_end, monolithic_start(False))
    errors = []
    for rtol in (1e-4, 1e-6, 1e-8, 1e-10):
        sub = _strong(fmus, rtol)
        tr = Master(Diagram([sub]), 0.05).run(t_end)
        got = np.array([tr[f"dmo.{k}"][-1, 0] for k in ("x1", "v1", "x2", "v2")])
        errors.append(float(np.max(np.abs(got - want))))
        assert sub.solver_stats["rhs"] > 0
    assert all(fine < coarse for coarse, fine in zip(errors, errors[1:], strict=False)), errors
    assert errors[-1] < 1e-7, errors
    # the start is the connected one and the acceleration sees the force of its time
    start = monolithic_start(False)
    assert tr["dmo.a1"][0, 0] == pytest.approx(start["a1"], abs=1e-12)


def test_strong_coupling_handles_the_events_of_its_fmus(fmu_model):
    """The bouncing ball (a state event at h = 0, restitution e) integrated by the
    strong coupling's solver: the first impact at sqrt(2 h0 / g), the bounce handled."""
    from hycosim.automaton import Subsystem
    from hycosim.components.fmi import FMUModelExchangeBlock

    ball = fmu_model("ball", 2)
    b = FMUModelExchangeBlock("ball", ball)
    sub = Subsystem("s", Diagram([b]), inputs={}, outputs={"h": "ball.h", "v": "ball.v"},
                    step=0.01, coupling="strong", rtol=1e-10, atol=1e-12)
    tr = Master(Diagram([sub]), 0.01).run(0.6)
    t_hit = np.sqrt(2 * 1.0 / 9.81)
    assert len(b.event_times) == 1 and b.event_times[0] == pytest.approx(t_hit, abs=1e-7)
    # after the bounce: v = -e v_impact, then free flight
    t = tr.t[-1]
    v_up = 0.7 * 9.81 * t_hit
    assert tr["s.v"][-1, 0] == pytest.approx(v_up - 9.81 * (t - t_hit), abs=1e-6)


def test_strong_coupling_options_are_checked(fmus):
    from hycosim.automaton import Subsystem, UnitDelay

    with pytest.raises(ParameterError, match=r"`coupling` must be one of \('weak', 'strong'\); "
                                             r"got 'tight'"):
        _strong(fmus, 1e-6, coupling="tight")
    with pytest.raises(ParameterError, match=r"`method` must be one of"):
        _strong(fmus, 1e-6, method="Euler")
    d = Diagram([UnitDelay("z", 1, period=0.1)])
    with pytest.raises(ParameterError, match=r"block 'z' has a period"):
        Subsystem("s", d, inputs={"u": "z.in"}, outputs={"y": "z.out"}, step=0.1,
                  coupling="strong")
    d = Diagram([UnitDelay("z", 1)])
    with pytest.raises(ParameterError, match=r"block 'z' is neither continuous"):
        Subsystem("s", d, inputs={"u": "z.in"}, outputs={"y": "z.out"}, step=0.1,
                  coupling="strong")


# -- libcosim's OspSystemStructure.xml -----------------------------------------------------
OSP = """<?xml version="1.0" encoding="UTF-8"?>
<OspSystemStructure xmlns="http://opensimulationplatform.com/MSMI/OSPSystemStructure"
                    version="0.1">
  <StartTime>0.0</StartTime>
  <BaseStepSize>0.001</BaseStepSize>
  <Algorithm>fixedStep</Algorithm>
  <Simulators>
    <Simulator name="mass" source="fmus/mass.fmu">
      <InitialValues>
        <InitialValue variable="steady"><Real value="1"/></InitialValue>
        <InitialValue variable="d"><Real value="0.4"/></InitialValue>
      </InitialValues>
    </Simulator>
    <Simulator name="coupling" source="fmus/coupling.fmu" stepSize="0.001">
      <InitialValues>
        <InitialValue variable="c"><Real value="4.0"/></InitialValue>
      </InitialValues>
    </Simulator>
  </Simulators>
  <Connections>
    <VariableConnection>
      <Variable simulator="coupling" name="F"/>
      <Variable simulator="mass" name="F"/>
    </VariableConnection>
    <VariableGroupConnection>
      <VariableGroup simulator="mass" name="motion"/>
      <VariableGroup simulator="coupling" name="motion of mass 1"/>
    </VariableGroupConnection>
  </Connections>
</OspSystemStructure>
"""
GROUPS = """<?xml version="1.0" encoding="UTF-8"?>
<OspModelDescription xmlns="http://opensimulationplatform.com/MSMI/OSPModelDescription"
                     version="0.1">
  <VariableGroups>
    <LinearMechanicalPort name="{name}">
      <LinearDisplacement name="{name} x"><Variable ref="{x}" unit="m"/></LinearDisplacement>
      <LinearVelocity name="{name} v"><Variable ref="{v}" unit="m/s"/></LinearVelocity>
    </LinearMechanicalPort>
  </VariableGroups>
</OspModelDescription>
"""
SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
    version="1.0" name="dmo">
  <ssd:System name="dmo">
    <ssd:Connectors/>
    <ssd:Elements>
      <ssd:Component name="mass" source="fmus/mass.fmu">
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="m"><ssv:Parameters>
            <ssv:Parameter name="steady"><ssv:Real value="1"/></ssv:Parameter>
            <ssv:Parameter name="d"><ssv:Real value="0.4"/></ssv:Parameter>
          </ssv:Parameters></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="coupling" source="fmus/coupling.fmu">
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="c"><ssv:Parameters>
            <ssv:Parameter name="c"><ssv:Real value="4.0"/></ssv:Parameter>
          </ssv:Parameters></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="coupling" startConnector="F" endElement="mass"
                      endConnector="F"/>
      <ssd:Connection startElement="mass" startConnector="x" endElement="coupling"
                      endConnector="x1"/>
      <ssd:Connection startElement="mass" startConnector="v" endElement="coupling"
                      endConnector="v1"/>
    </ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0.0"/>
</ssd:SystemStructureDescription>
"""


def _osp_folder(fmus, tmp_path) -> Path:
    import shutil

    (tmp_path / "fmus").mkdir()
    for name in ("mass", "coupling"):
        shutil.copy(fmus[(name, 2)], tmp_path / "fmus" / f"{name}.fmu")
    (tmp_path / "fmus" / "mass_OspModelDescription.xml").write_text(
        GROUPS.format(name="motion", x="x", v="v"))
    (tmp_path / "fmus" / "coupling_OspModelDescription.xml").write_text(
        GROUPS.format(name="motion of mass 1", x="x1", v="v1"))
    (tmp_path / "OspSystemStructure.xml").write_text(OSP)
    (tmp_path / "dmo.ssd").write_text(SSD)
    return tmp_path


def test_read_osp_equals_the_hand_written_ssd(fmus, tmp_path):
    from hycosim.components.fmi import read_osp, read_ssp

    folder = _osp_folder(fmus, tmp_path)
    osp = read_osp(folder / "OspSystemStructure.xml")
    ssd = read_ssp(folder / "dmo.ssd")
    assert sorted(osp.blocks) == sorted(ssd.blocks) == ["coupling", "mass"]
    for n in osp.blocks:
        assert osp.blocks[n].parameters == ssd.blocks[n].parameters, n
    assert sorted(map(str, osp.connections)) == sorted(map(str, ssd.connections))
    assert osp.ssp.step == 1e-3 and osp.default_experiment == (0.0, None)
    # mass.a depends on F: a loop of the two blocks, solved by iteration
    a = Master(osp, 1e-3, scheme="iterate").run(0.2)
    b = Master(ssd, 1e-3, scheme="iterate").run(0.2)
    assert set(a.signals) == set(b.signals)
    assert max(float(np.max(np.abs(a[k] - b[k]))) for k in a.signals) == 0.0
    assert a["mass.x"][0, 0] == pytest.approx(4.0 * 2.0 / (10.0 + 4.0), abs=1e-8)


def test_run_ssp_runs_an_osp_system_structure(fmus, tmp_path, capsys):
    import json

    from hycosim.studies.cli import main

    folder = _osp_folder(fmus, tmp_path)
    out = tmp_path / "o"
    assert main(["run-ssp", str(folder / "OspSystemStructure.xml"), "--stop", "0.05",
                 "--set", "coupling.c=5", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["step"] == 1e-3 and "BaseStepSize" in s["step_source"]
    assert s["initialization"]["mode"] == "connected"
    tr = np.load(out / "trace.npz")
    assert tr["mass.x"][0, 0] == pytest.approx(5.0 * 2.0 / (10.0 + 5.0), abs=1e-8)


def test_read_osp_refuses_what_it_cannot_read(fmus, tmp_path):
    from hycosim.components.fmi import read_osp

    folder = _osp_folder(fmus, tmp_path)
    path = folder / "OspSystemStructure.xml"
    with pytest.raises(ParameterError, match=r"does not exist"):
        read_osp(folder / "nope.xml")
    path.write_text(OSP.replace('name="motion of mass 1"', 'name="motion of mass one"'))
    with pytest.raises(ParameterError, match=r"the simulator 'coupling' has no variable group "
                                             r"'motion of mass one' \(did you mean 'motion of "
                                             r"mass 1'\?\)"):
        read_osp(path)
    path.write_text(OSP.replace("<VariableConnection>", "<SignalConnection>").replace(
        "</VariableConnection>", "</SignalConnection>"))
    with pytest.raises(ParameterError, match=r"SignalConnection is not supported"):
        read_osp(path)
    path.write_text(OSP.replace('<Variable simulator="coupling" name="F"/>',
                                '<Variable simulator="coupling" name="c"/>'))
    with pytest.raises(ParameterError, match=r"coupling\.c and mass\.F are not an output and "
                                             r"an input"):
        read_osp(path)
    path.write_text(OSP.replace('<Real value="0.4"/>', '<Real value="heavy"/>'))
    with pytest.raises(ParameterError, match=r"'heavy' is not a Real"):
        read_osp(path)
    path.write_text(OSP.replace("fixedStep", "ecco"))
    with pytest.raises(ParameterError, match=r"only the fixedStep algorithm is supported"):
        read_osp(path)
