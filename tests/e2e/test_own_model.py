"""Your own model under ``hycosim run`` and ``hycosim sweep`` (studies.model): a Python file
that builds a Diagram, an FMU and an SSP of two FMUs; their parameters by name; sweeps of
them interrupted and resumed, on Dask, and in batches.

The FMU is the repository's Van der Pol test model (fmus/models vdp, FMI 2.0); the SSP is
two of them, A driving B's forcing input through a gain of 0.5 (as
studies/examples/vdp_pair.ssd ships it). The Python model is studies/examples/oscillator.py,
a mass-spring-damper shaken by a seeded random force.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hycosim.automaton import Affine, Diagram, Master, ParameterError, Trace
from hycosim.components.fmi import FMUBlock
from hycosim.fmus.build import build_model
from hycosim.studies import sweep
from hycosim.studies.cli import main
from hycosim.studies.model import is_model, load_model, simulate_model

from tests.helpers import ROOT, line_count, serial_pool, wait_until

EXAMPLES = ROOT / "studies" / "examples"
OSCILLATOR = EXAMPLES / "oscillator.py"


@pytest.fixture(scope="module")
def vdp(tmp_path_factory):
    return build_model("vdp", 2, tmp_path_factory.mktemp("own_model_fmus"))


@pytest.fixture(scope="module")
def pair(vdp, tmp_path_factory):
    """The shipped SSD (studies/examples/vdp_pair.ssd) as an .ssp archive with the FMU."""
    ssd = (EXAMPLES / "vdp_pair.ssd").read_text().replace("../../fmus/build/vdp-fmi2.fmu",
                                                          "resources/vdp.fmu")
    path = tmp_path_factory.mktemp("own_model_ssp") / "pair.ssp"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.write(vdp, "resources/vdp.fmu")
    return path


def _by_hand(vdp: Path, mu_a: float, mu_b: float) -> Diagram:
    """The pair wired by hand: the independent check of what the SSP's bindings set."""
    d = Diagram([FMUBlock("A", vdp, inputs={}, outputs={"x0": "x0", "x1": "x1"},
                          parameters={"mu": mu_a}),
                 FMUBlock("B", vdp, inputs={"f": "f"}, outputs={"x0": "x0", "x1": "x1"},
                          parameters={"mu": mu_b}),
                 Affine("gain", 0.5, 0.0)])
    d.connect("A.x0", "gain.in")
    d.connect("gain.out", "B.f")
    return d


def _rows(out: Path) -> list[dict]:
    """The stored rows by key, without their timing (the only columns that may differ)."""
    rows = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    for r in rows:
        r.pop("wall_time_s", None), r.pop("cpu_time_s", None)
    return sorted(rows, key=lambda r: r["key"])


# ------------------------------------------------------------------------------ run

def test_python_model_matches_the_exact_solution_and_reruns_from_its_folder(tmp_path, capsys):
    """sigma = 0: x(t) = x0 e^{-zeta w t} (cos wd t + zeta w / wd sin wd t) exactly; the
    RK4 step of 0.01 s is accurate to 1e-7 over 10 s."""
    out = tmp_path / "run"
    assert main(["run", str(OSCILLATOR), "--set", "sigma=0", "--set", "k=9", "--set", "c=0.6",
                 "--out", str(out), "--format", "npz,csv"]) == 0
    assert "oscillator (python): 1000 steps of 0.01 s" in capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok" and s["parameters"]["k"] == 9.0 and s["dt_source"] == \
        "the model's DT"
    tr = Trace.load_npz(out / "trace.npz")
    w, zeta = 3.0, 0.6 / (2 * 3.0)
    wd = w * math.sqrt(1 - zeta ** 2)
    t = tr.t
    exact = np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta * w / wd * np.sin(wd * t))
    assert np.max(np.abs(tr["x"] - exact)) < 1e-7
    assert s["metrics"]["final_x_m"] == pytest.approx(exact[-1], abs=1e-7)
    assert (out / "figures" / "overview.png").is_file() and (out / "trace.csv").is_file()
    # the folder's scenario.toml runs it again, bit for bit
    again = tmp_path / "again"
    assert main(["run", str(out / "scenario.toml"), "--out", str(again), "--no-figures"]) == 0
    np.testing.assert_array_equal(Trace.load_npz(again / "trace.npz")["x"], tr["x"])


def test_the_seed_reaches_a_python_model_and_a_batch_equals_its_copies():
    ms = load_model(OSCILLATOR, {"seed": 3, "duration": 2.0})
    (one, s1), = simulate_model(ms)
    (other, _), = simulate_model(load_model(OSCILLATOR, {"seed": 4, "duration": 2.0}))
    assert np.max(np.abs(one["x"] - other["x"])) > 1e-3  # the seed matters
    runs = simulate_model(ms, seeds=[4, 3, 5])
    np.testing.assert_array_equal(runs[1][0]["x"], one["x"])
    np.testing.assert_array_equal(runs[0][0]["x"], other["x"])
    assert runs[1][1]["metrics"] == s1["metrics"] and runs[1][1]["seed"] == 3


def test_ssp_parameters_by_name_equal_the_system_wired_by_hand(pair, vdp, tmp_path):
    out = tmp_path / "ssp"
    assert main(["run", str(pair), "--set", "B.mu=3.0", "--set", "A.mu=0.5", "--set",
                 "dt=0.01", "--duration", "4", "--out", str(out), "--no-figures"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["kind"] == "ssp" and s["parameters"] == {"B.mu": 3.0, "A.mu": 0.5}
    tr = Trace.load_npz(out / "trace.npz")
    want = Master(_by_hand(vdp, 0.5, 3.0), 0.01).run(4.0)
    for k in ("A.x0", "B.x0", "B.x1"):
        np.testing.assert_allclose(tr[k], want[k], rtol=0, atol=1e-12)
    # the SSD's own bindings (A.mu = 1, B.mu = 2) when nothing is set; they differ
    base = simulate_model(load_model(pair, {"dt": 0.01, "duration": 4.0}))[0][0]
    np.testing.assert_allclose(base["B.x0"], Master(_by_hand(vdp, 1.0, 2.0), 0.01).run(4.0)
                               ["B.x0"], rtol=0, atol=1e-12)
    assert np.max(np.abs(base["B.x0"] - tr["B.x0"])) > 1e-2
    assert s["metrics"]["B.x0.final"] == pytest.approx(float(want["B.x0"][-1, 0]), abs=1e-12)
    assert s["metrics"]["B.x0.max_abs"] == pytest.approx(float(np.max(np.abs(want["B.x0"]))),
                                                         abs=1e-12)


def test_an_fmu_by_itself_with_its_start_values(vdp, tmp_path):
    ms = load_model(vdp, {"mu": 3.0, "dt": 0.01, "duration": 2.0})
    tr, s = simulate_model(ms)[0]
    want = Master(Diagram([FMUBlock("vdp_fmi2", vdp, parameters={"mu": 3.0})]), 0.01).run(2.0)
    np.testing.assert_array_equal(tr["vdp_fmi2.x0"], want["vdp_fmi2.x0"])
    assert s["status"] == "ok" and s["kind"] == "fmu"


_BAD_BUILD = "from hycosim.automaton import Diagram\nDT = 0.1\nDURATION = 1.0\n"


@pytest.mark.parametrize("text, over, match", [
    (None, {"kk": 1.0}, r"`kk` is no parameter of the model 'oscillator.py' \(did you mean "
     r"'k'\?\); its parameters \(PARAMETERS\): m, k, c, sigma, x0"),
    (None, {"k": "stiff"}, r"parameter `k` must be a float \(its default is 4.0\); got 'stiff'"),
    (None, {"scheme": "gauss"}, r"`scheme` must be one of auto, gauss-seidel, jacobi; got "
     r"'gauss'"),
    (None, {"dt": 0}, r"`dt` must be a number > 0; got 0"),
    (None, {"ssd": "x"}, r"`ssd` chooses a system description of an SSP"),
    (None, {"output.every": 2}, r"unknown key `output.every`"),
    (None, {"seed": -1}, r"`seed` must be an int in \[0, 2\*\*63 - 1\]; got -1"),
    ("x = 1\n", {}, r"must define build\(params\) returning a Diagram"),
    ("raise RuntimeError('oops')\n", {}, r"failed to import: RuntimeError: oops"),
    (_BAD_BUILD + "PARAMETERS = [1]\ndef build(p):\n    return Diagram()\n", {},
     r"`PARAMETERS` in .* must be a dict"),
    ("def build(p):\n    pass\n", {}, r"sets no DT; give the step as `dt`"),
    ("DT = 0.1\ndef build(p):\n    pass\n", {}, r"sets no DURATION; give `duration`"),
])
def test_model_errors_name_what_is_wrong(tmp_path, text, over, match):
    path = OSCILLATOR
    if text is not None:
        path = tmp_path / "m.py"
        path.write_text(text)
    with pytest.raises(ParameterError, match=match):
        load_model(path, over)


def test_build_and_batch_contract_errors(tmp_path):
    p = tmp_path / "m.py"
    p.write_text(_BAD_BUILD + "def build(params):\n    return 3\n")
    with pytest.raises(ParameterError, match=r"build\(\) of the model 'm.py' must return a "
                                             r"Diagram; got int"):
        simulate_model(load_model(p))
    with pytest.raises(ParameterError, match=r"several seeds at once need a model with "
                                             r"BATCH = True"):
        simulate_model(load_model(p), seeds=[1, 2])
    p.write_text(_BAD_BUILD + "from hycosim.automaton import Constant\nBATCH = True\n"
                 "def build(params, seeds):\n    return Diagram([Constant('c', [1.0, 2.0, "
                 "3.0])])\n")
    with pytest.raises(ParameterError, match=r"BATCH = True must record every signal with the "
                                             r"copy as its second axis, \(K, 2, ...\); signal "
                                             r"'c.out' has shape \(11, 3\)"):
        simulate_model(load_model(p), seeds=[1, 2])
    p.write_text(_BAD_BUILD + "from hycosim.automaton import Constant\ndef build(params):\n"
                 "    return Diagram([Constant('c', 1.0)])\ndef metrics(trace):\n"
                 "    return 1 / 0\n")
    tr, s = simulate_model(load_model(p))[0]
    assert s["status"] == "failed" and s["error"]["message"] == \
        "metrics(): ZeroDivisionError: division by zero" and len(tr.t) == 11


def test_run_refuses_the_formation_options_for_a_model(tmp_path, capsys):
    for extra in (["--controller", "mpc"], ["--plant", "fmu"], ["--layout", "agents"],
                  ["--animate"]):
        assert main(["run", str(OSCILLATOR), *extra, "--out", str(tmp_path / "x")]) == 2
        opt = extra[0]
        assert f"hycosim run: error: `{opt}` sets the formation's scenarios" in \
            capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert is_model(OSCILLATOR) and not is_model("paper-noise")


def test_run_isolated_model(tmp_path):
    out = tmp_path / "iso"
    assert main(["run", str(OSCILLATOR), "--isolate", "--duration", "1", "--out", str(out),
                 "--no-figures"]) == 0
    here = simulate_model(load_model(OSCILLATOR, {"duration": 1.0}))[0][0]
    np.testing.assert_array_equal(Trace.load_npz(out / "trace.npz")["x"], here["x"])


# ------------------------------------------------------------------------------ sweeps

SSP_SPEC = """
base = "{base}"
[set]
dt = 0.005
duration = 10.0
[vary]
"A.mu" = [0.5, 1.0, 2.0]
"B.mu" = [0.5, 1.0, 2.0, 4.0]
"""

PY_SPEC = """
base = "{base}"
seeds = {{ start = 1, stop = 6 }}
[set]
duration = 10.0
[vary]
k = [1.0, 4.0]
c = [0.2, 0.8]
"""


def _sweep_in_a_process(spec: Path, out: Path, sig: int, group: bool, total: int) -> str:
    """``hycosim sweep`` in a child process, stopped by ``sig`` once two runs are stored;
    returns its stderr."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "hycosim.studies.cli", "sweep", str(spec),
                             "--out", str(out), "--workers", "1", "--batch", "1",
                             "--no-figures"], cwd=spec.parent, env=env,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        wait_until(lambda: line_count(out / "runs.jsonl") >= 2 or proc.poll() is not None, 120,
                   "two stored runs")
        if group:
            os.killpg(proc.pid, sig)  # Ctrl-C reaches the whole process group
        else:
            os.kill(proc.pid, sig)
        err = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + sig, err
    stored = line_count(out / "runs.jsonl")
    assert 2 <= stored < total, f"{stored} of {total} runs stored: not stopped mid-sweep"
    assert f"interrupted by {signal.Signals(sig).name}:" in err and "--resume" in err
    return err


def test_ssp_sweep_over_two_parameters_sigterm_then_resume(pair, tmp_path):
    spec = tmp_path / "ssp.toml"
    spec.write_text(SSP_SPEC.format(base=pair.as_posix()))
    out = tmp_path / "out"
    _sweep_in_a_process(spec, out, signal.SIGTERM, group=False, total=12)
    assert not json.loads((out / "sweep.json").read_text())["complete"]
    res = sweep.run_sweep(spec, out, resume=True, executor=serial_pool, figures=False,
                          progress=False)
    assert res.complete and res.done == 12
    fresh = sweep.run_sweep(spec, tmp_path / "fresh", executor=serial_pool, progress=False)
    assert _rows(out) == _rows(tmp_path / "fresh")  # every run once, the same rows
    rows = _rows(out)
    assert len({r["key"] for r in rows}) == 12 and all(r["status"] == "ok" for r in rows)
    # the rows are the runs of the system wired by hand
    r = next(x for x in rows if x["A.mu"] == 2.0 and x["B.mu"] == 4.0)
    want = Master(_by_hand(pair_fmu(pair, tmp_path), 2.0, 4.0), 0.005).run(10.0)
    assert r["B.x0.rms"] == pytest.approx(float(np.sqrt(np.mean(want["B.x0"] ** 2))),
                                          abs=1e-12)
    labels = [c["label"] for c in fresh.cases]
    assert labels[0] == "A.mu=0.5, B.mu=0.5"  # keys that share a last part stay whole
    assert (tmp_path / "fresh" / "figures" / "vs_B.mu.png").is_file()
    report = (tmp_path / "fresh" / "REPORT.md").read_text()
    assert "`B.x0.rms`" in report and "| 11: A.mu=2, B.mu=4 | 1 | 1 |" in report


def pair_fmu(pair: Path, tmp_path: Path) -> Path:
    """The FMU inside the archive ``pair``."""
    with zipfile.ZipFile(pair) as z:
        return Path(z.extract("resources/vdp.fmu", tmp_path / "unzipped"))


def test_python_sweep_sigint_then_resume_and_dask_and_batches(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    spec = tmp_path / "py.toml"
    spec.write_text(PY_SPEC.format(base=OSCILLATOR.as_posix()))
    out = tmp_path / "out"
    _sweep_in_a_process(spec, out, signal.SIGINT, group=True, total=24)
    res = sweep.run_sweep(spec, out, resume=True, workers=2, figures=False, progress=False)
    assert res.complete and res.done == 24
    fresh = sweep.run_sweep(spec, tmp_path / "fresh", executor=serial_pool, progress=False,
                            figures=False)
    assert fresh.complete
    assert _rows(out) == _rows(tmp_path / "fresh")
    # seeds matter: a case's rows differ
    rms = [r["rms_x_m"] for r in _rows(out) if r["case"] == 0]
    assert len(set(rms)) == 6
    # batches of seeds (the model's BATCH = True) give the same rows
    sweep.run_sweep(spec, tmp_path / "batched", executor=serial_pool, batch=4, progress=False,
                    figures=False)
    assert _rows(tmp_path / "batched") == _rows(out)
    # the aggregates are the model's own metrics
    doc = json.loads((tmp_path / "fresh" / "sweep.json").read_text())
    assert doc["spec"]["metrics"] == ["rms_x_m", "final_x_m", "final_energy_J"]
    m = doc["cases"][0]["metrics"]["rms_x_m"]
    assert m["n"] == 6 and m["mean"] == pytest.approx(np.mean(rms), rel=1e-12)
    t = pq.read_table(tmp_path / "fresh" / "runs.parquet").to_pylist()
    assert sorted(r["key"] for r in t) == [r["key"] for r in _rows(out)]


def test_python_sweep_on_dask_gives_the_local_rows(tmp_path):
    pytest.importorskip("dask.distributed")
    spec = tmp_path / "py.toml"
    spec.write_text(PY_SPEC.format(base=OSCILLATOR.as_posix()).replace("stop = 6", "stop = 3"))
    a = sweep.run_sweep(spec, tmp_path / "dask", dask="local", workers=2, figures=False,
                        progress=False, batch=2)
    assert a.executor.startswith("dask LocalCluster") and a.done == a.total == 12
    sweep.run_sweep(spec, tmp_path / "serial", executor=serial_pool, figures=False, progress=False)
    assert _rows(tmp_path / "dask") == _rows(tmp_path / "serial")


def test_the_shipped_model_sweeps_expand(vdp, tmp_path):
    """studies/sweeps/ssp-vdp.toml and oscillator.toml, with the SSD's FMU where it points
    (a copy of the layout: nothing is written into the repository)."""
    for sub, name in (("sweeps", "ssp-vdp.toml"), ("sweeps", "oscillator.toml"),
                      ("examples", "vdp_pair.ssd"), ("examples", "oscillator.py")):
        (tmp_path / "studies" / sub).mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / "studies" / sub / name, tmp_path / "studies" / sub / name)
    (tmp_path / "fmus" / "build").mkdir(parents=True)
    shutil.copy(vdp, tmp_path / "fmus" / "build" / "vdp-fmi2.fmu")
    spec = sweep.load_spec(tmp_path / "studies" / "sweeps" / "ssp-vdp.toml")
    cases, tasks = sweep.expand(spec)
    assert spec["model"] and len(cases) == len(tasks) == 12
    assert {tuple(c["values"]) for c in cases} == {("A.mu", "B.mu")}
    cases, tasks = sweep.expand(sweep.load_spec(tmp_path / "studies" / "sweeps" /
                                                "oscillator.toml"))
    assert len(cases) == 6 and len(tasks) == 30
    assert {"ssp-vdp", "oscillator"} <= set(sweep.builtin_sweeps())


def test_sweep_keys_of_a_model_are_checked_before_anything_runs(pair, tmp_path):
    spec = tmp_path / "bad.toml"
    spec.write_text(SSP_SPEC.format(base=pair.as_posix()).replace('"B.mu" = [0.5, 1.0, 2.0, 4.0]',
                                                                   '"B.muu" = [1.0]'))
    with pytest.raises(ParameterError, match=r"case 0 \(A.mu=0.5, B.muu=1.0\): SSP element "
                                             r".*has no variable 'muu' \(did you mean 'mu'\?\)"):
        sweep.run_sweep(spec, tmp_path / "o", executor=serial_pool, progress=False)
    assert not (tmp_path / "o" / "runs.jsonl").exists()


def test_the_docs_example_runs_as_written_and_matches_the_exact_lag(tmp_path, capsys):
    """docs/own_model.md's Python model: y(t) = gain (1 - e^{-(t - 1)/tau}) after the step
    at t = 1 s; the step input is exact, so y(10) matches to the RK4 error (1e-9)."""
    page = (ROOT / "docs" / "own_model.md").read_text()
    code = page.split("```python\n", 1)[1].split("```", 1)[0]
    (tmp_path / "my_model.py").write_text(code)
    out = tmp_path / "run"
    assert main(["run", str(tmp_path / "my_model.py"), "--set", "tau=4", "--out", str(out),
                 "--no-figures"]) == 0
    got = json.loads((out / "summary.json").read_text())["metrics"]["final_y"]
    assert got == pytest.approx(1 - math.exp(-9 / 4), abs=1e-9)


def test_a_model_file_sets_the_run_and_the_parameters(pair, tmp_path):
    """A hand-written model file (paths relative to it, [parameters] with dotted names) is
    the same run as the overrides; --set goes over the file."""
    shutil.copy(pair, tmp_path / "pair.ssp")
    (tmp_path / "m.toml").write_text('model = "pair.ssp"\nduration = 2.0\ndt = 0.01\n'
                                     '[parameters]\n"B.mu" = 3.0\n')
    ms = load_model(tmp_path / "m.toml")
    assert ms.model == str((tmp_path / "pair.ssp").resolve()) and ms.parameters == \
        {"B.mu": 3.0} and ms.source == str((tmp_path / "m.toml").resolve())
    by_file = simulate_model(ms)[0][0]
    by_set = simulate_model(load_model(tmp_path / "pair.ssp", {"duration": 2.0, "dt": 0.01,
                                                               "B.mu": 3.0}))[0][0]
    np.testing.assert_array_equal(by_file["B.x0"], by_set["B.x0"])
    over = load_model(tmp_path / "m.toml", {"parameters.B.mu": 1.5, "duration": 1.0})
    assert over.parameters == {"B.mu": 1.5} and over.duration == 1.0
    (tmp_path / "bad.toml").write_text('model = "pair.zip"\n')
    with pytest.raises(ParameterError, match=r"key `model` of .* must name a .py, .fmu, .ssp, "
                                             r".ssd file; got 'pair.zip'"):
        load_model(tmp_path / "bad.toml")


_SELF_SIGNAL = """
import os, signal
from hycosim.automaton import Block, Diagram
DT, DURATION = 0.1, 100.0

class Clock(Block):
    def __init__(self):
        super().__init__("clock", outputs={"t": 1})
    def output(self, t):
        self.y["t"] = [t]
    def do_step(self, t, h):
        if abs(t - 1.0) < 1e-9:  # SIGINT to ourselves, as Ctrl-C would
            os.kill(os.getpid(), signal.SIGINT)

def build(params):
    return Diagram([Clock()])
"""


def test_sigint_stops_a_model_run_at_a_step_and_keeps_its_trace(tmp_path, capsys):
    (tmp_path / "clock.py").write_text(_SELF_SIGNAL)
    out = tmp_path / "run"
    assert main(["run", str(tmp_path / "clock.py"), "--out", str(out)]) == 130
    assert "hycosim run: interrupted by SIGINT at t = 1.1 s" in capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["signal"] == "SIGINT" and s["t_reached"] == \
        pytest.approx(1.1)
    assert Trace.load_npz(out / "trace.npz")["clock.t"][-1, 0] == pytest.approx(1.1)
    assert not (out / "figures").exists()  # a stopped run exits promptly
