"""``hycosim sweep``: spec checking, case expansion, the row store, aggregation,
the local pool against Dask, and interrupt / resume."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies import sweep
from hycosim.studies.cli import main

from tests.helpers import ROOT, line_count, serial_pool, wait_until

# 20 short runs whose rows differ from seed to seed (the noise starts at t = 0).
SHORT = """
base = "paper-noise"
seeds = {{ start = 1, stop = 5 }}
[set]
duration = {duration}
"disturbance.noise_start" = 0.0
"disturbance.constant_start" = 0.0
[vary]
"controller.hybrid.eps" = [0.0005, 0.001]
"controller.kind" = ["hybrid", "mpc"]
"""


def _spec(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# ---------------------------------------------------------------------------- the spec

@pytest.mark.parametrize("text, match", [
    ('base = "paper-noise"\n[vary]\n"controler.eps" = [0.001]\n', (r"unknown scenario key "
     r"`controler`.*did you mean 'controller'")),
    ('base = "paper-noise"\n[vary]\n"controller.epsilon" = [0.001]\n', (r"case 0 .*"
     r"`controller.epsilon`.*did you mean 'hybrid.eps'")),
    ('base = "paper-noise"\n[vary]\n"controller.hybrid.eps" = [0.001, -1.0]\n',
     r"case 1 \(controller.hybrid.eps=-1.0\).*`controller.hybrid.eps` must be > 0; got -1.0"),
    ('base = "paper-noise"\n[vary]\n"fault.eta" = [0.5]\n', (r"`fault.eta` needs a fault.*"
     r"no \[\[fault\]\]")),
    ('base = "paper-fault"\n[vary]\n"fault[1].eta" = [0.5]\n',
     r"`fault\[1\].eta`: fault index must be in \[0, 0\]; got 1"),
    ('base = "paper-fault"\n[vary]\n"fault.etta" = [0.5]\n', r"`fault\[0\].etta`"),
    ('base = "paper-fault"\n[vary]\n"fault.eta" = [1.5]\n', r"eta in \[0, 1\]"),
    ('base = "paper-noise"\n[vary]\nseed = [1, 2]\n', r"`seed` is set by the spec key `seeds`"),
    ('base = "paper-noise"\n[vary]\n"controller.hybrid.eps" = 0.001\n',
     r"`vary.controller.hybrid.eps` must be a non-empty list"),
    ('base = "paper-noise"\nseed = [1]\n', r"unknown spec key `seed`.*did you mean 'seeds'"),
    ('base = "paper-noiz"\n', r"`scenario` 'paper-noiz'.*did you mean 'paper-noise'"),
    ('seeds = [1]\n', r"spec key `base` must name"),
    ('base = "paper-noise"\nseeds = { start = 1 }\n', r"`seeds` must be a list of ints or"),
    ('base = "paper-noise"\nseeds = [1, 1]\n', r"`seeds` must not repeat"),
    ('base = "paper-noise"\nseeds = []\n', r"`seeds` must hold at least one int"),
    ('base = "paper-noise"\nmetrics = "rms"\n', r"`metrics` must be a non-empty list"),
    ('base = "paper-noise"\n[vary]\n"controller.kind" = ["hybrid", "hybrid"]\n',
     r"case 1 repeats case 0"),
    ('base = "paper-noise"\ncases = [{}, { "controller.hybrid.eps" = 0.0007 }]\n',
     r"case 1 repeats case 0: \{'controller.hybrid.eps': 0.0007\}"),
])
def test_spec_errors_name_the_key(tmp_path, text, match):
    with pytest.raises(ParameterError, match=match):
        sweep.expand(sweep.load_spec(_spec(tmp_path, text)))


def test_expand_grid_faults_and_keys(tmp_path):
    text = ('base = "paper-fault"\nseeds = { start = 3, stop = 7, step = 2 }\n'
            'cases = [{ "controller.kind" = "hybrid" }, { "controller.kind" = "mpc" }]\n'
            '[vary]\n"fault.eta" = [0.7, 0.9]\nformation.k2 = [2.0, 3.0, 4.0]\n')
    spec = sweep.load_spec(_spec(tmp_path, text))
    assert spec["seeds"] == [3, 5, 7]
    assert list(spec["grid"]) == ["fault.eta", "formation.k2"]  # bare dotted keys flattened
    cases, tasks = sweep.expand(spec)
    assert len(cases) == 2 * 2 * 3 and len(tasks) == 3 * len(cases)
    assert len({t["key"] for t in tasks}) == len(tasks)
    t = tasks[0]
    assert t["overrides"]["fault"] == [{"agent": 1, "rotor": 0, "eta": 0.7, "t_start": 10.0}]
    assert t["values"] == {"controller.kind": "hybrid", "fault.eta": 0.7, "formation.k2": 2.0}
    # The key depends on the run only: the same spec expands to the same keys, and
    # fault[0].eta names the same runs as fault.eta when there is one fault.
    assert [x["key"] for x in sweep.expand(spec)[1]] == [x["key"] for x in tasks]
    spec["grid"] = {"fault[0].eta": [0.7, 0.9], "formation.k2": [2.0, 3.0, 4.0]}
    assert [x["key"] for x in sweep.expand(spec)[1]] == [x["key"] for x in tasks]
    # fault[0].eta sets one fault; with two faults, fault.eta sets both.
    two = tmp_path / "two.toml"
    two.write_text((ROOT / "studies/scenarios/paper-fault.toml").read_text()
                   + "\n[[fault]]\nagent = 2\nrotor = 3\neta = 0.9\nt_start = 5.0\n")
    for key, etas in (("fault.eta", [0.5, 0.5]), ("fault[1].eta", [0.7, 0.5])):
        spec = sweep.load_spec({"base": str(two), "vary": {key: [0.5]}})
        over = sweep.expand(spec)[1][0]["overrides"]
        assert [f["eta"] for f in over["fault"]] == etas


def test_base_file_next_to_the_spec_and_default_seed(tmp_path):
    (tmp_path / "mine.toml").write_text('name = "mine"\nseed = 42\nduration = 1.0\n')
    spec = sweep.load_spec(_spec(tmp_path, 'base = "mine.toml"\n'))
    assert spec["base"] == str(tmp_path / "mine.toml")
    _, tasks = sweep.expand(spec)
    assert [t["seed"] for t in tasks] == [42]


def test_shipped_specs_expand():
    # the specs of models (ssp-vdp needs its FMU built) expand in tests/e2e/test_own_model.py
    names = [n for n in sweep.builtin_sweeps() if not sweep.load_spec(n)["model"]]
    assert set(names) >= {"eps", "fault-eta", "monte-carlo"}
    sizes = {n: len(sweep.expand(sweep.load_spec(n))[1]) for n in names}
    assert sizes["monte-carlo"] == 1000
    # the regimes' mechanism sweeps: 12 seeds of the MPC, the tube and the hybrid
    assert all(sizes[f"regime-{r}"] == 36 for r in ("bounds", "worst-case", "mismatch"))


# ---------------------------------------------------------------------------- rows, store, stats

def test_flatten_summary_columns():
    summary = {"metrics": {"a": 1.5, "per_agent": [1.0, 2.0], "nested": [[1, 2], [3, 4]],
                           "text": "skipped"},
               "switches": [{"agent": 0}, {"agent": 1}, {"agent": 0}],
               "time_in_tube_s": [0.5, 0.0], "solver": {"fallbacks": 2, "median_us": 12.0}}
    assert sweep.flatten_summary(summary) == {
        "a": 1.5, "per_agent[0]": 1.0, "per_agent[1]": 2.0, "nested[0][0]": 1,
        "nested[0][1]": 2, "nested[1][0]": 3, "nested[1][1]": 4, "switches": 3,
        "time_in_tube_s[0]": 0.5, "time_in_tube_s[1]": 0.0, "solver.fallbacks": 2}


def _row(key: str, **kw) -> dict:
    return {"key": key, "case": 0, "seed": 1, "status": "ok", **kw}


def test_row_store_drops_a_torn_line_and_locks(tmp_path):
    store = sweep.RowStore(tmp_path)
    store.append(_row("a", x=1))
    with pytest.raises(ParameterError, match="is in use by another sweep"):
        sweep.RowStore(tmp_path)
    store.close()
    with open(tmp_path / "runs.jsonl", "ab") as fh:
        fh.write(b'{"key": "b", "x"')  # a writer killed mid-line
    store = sweep.RowStore(tmp_path)
    assert store.rows == [_row("a", x=1)]
    store.append(_row("c", x=3))
    store.close()
    lines = (tmp_path / "runs.jsonl").read_text().splitlines()
    assert [json.loads(x)["key"] for x in lines] == ["a", "c"]


def test_aggregate_statistics():
    cases = [{"index": 0, "values": {}, "label": "base"}]
    rows = [{"case": 0, "status": s, "m": v, "p[0]": v, "p[1]": 10 - v,
             "constraint_violations": c, "error": ""}
            for s, v, c in (("ok", 1.0, 0), ("ok", 2.0, 3), ("lost-control", 3.0, 0),
                            ("ok", 4.0, 1))]
    rows.append({"case": 0, "status": "failed", "error": "SimulationError: x"})
    (a,) = sweep.aggregate(cases, rows, ["m", "p", "absent"])
    assert a["status"] == {"ok": 3, "lost-control": 1, "lost-formation": 0, "failed": 1,
                           "interrupted": 0}
    assert (a["runs_with_violations"], a["constraint_violations"]) == (2, 4)
    assert a["errors"] == ["SimulationError: x"]
    s = a["metrics"]["m"]
    # mean 2.5, sample std sqrt(5/3), t_{0.975, 3} = 3.182446305 (tables)
    half = 3.182446305 * math.sqrt(5 / 3) / 2
    assert s["n"] == 4 and s["mean"] == pytest.approx(2.5, abs=1e-12)
    assert s["ci95"] == pytest.approx([2.5 - half, 2.5 + half], abs=1e-8)
    assert (s["min"], s["max"]) == (1.0, 4.0)
    assert a["metrics"]["max(p)"]["min"] == 6.0 and a["metrics"]["max(p)"]["max"] == 9.0
    assert set(a["metrics"]) == {"m", "p[0]", "p[1]", "max(p)"}


# ---------------------------------------------------------------------------- runs

def _rows_without_time(out: Path) -> list[dict]:
    with open(out / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        r.pop("wall_time_s"), r.pop("cpu_time_s")
    return rows


def test_local_pool_and_dask_local_give_identical_rows(tmp_path):
    pytest.importorskip("dask.distributed")
    pq = pytest.importorskip("pyarrow.parquet")
    spec = _spec(tmp_path, SHORT.format(duration=0.5))
    a = sweep.run_sweep(spec, tmp_path / "local", workers=2, progress=False)
    b = sweep.run_sweep(spec, tmp_path / "dask", dask="local", workers=2, figures=False,
                        progress=False)
    assert a.executor.startswith("local pool") and b.executor.startswith("dask LocalCluster")
    assert a.total == a.done == b.done == 20
    ra, rb = _rows_without_time(tmp_path / "local"), _rows_without_time(tmp_path / "dask")
    assert ra == rb
    assert all(r["status"] == "ok" for r in ra)
    # seeds matter: the rows of one case are not all alike (else the comparison is empty)
    assert len({r["formation_rms_error_m"] for r in ra if r["case"] == "0"}) == 5
    # Parquet holds the same rows as the CSV, with the named columns first
    t = pq.read_table(tmp_path / "local" / "runs.parquet").to_pylist()
    assert t[0]["controller.hybrid.eps"] == 0.0005 and t[0]["controller.kind"] == "hybrid"
    assert [r["key"] for r in t] == [r["key"] for r in ra]
    assert t[3]["formation_rms_error_m"] == float(ra[3]["formation_rms_error_m"])
    assert list(t[0])[:7] == ["case", "seed", "status", "controller.hybrid.eps", "controller.kind",
                              "wall_time_s", "cpu_time_s"]
    # aggregates and figures
    doc = json.loads((tmp_path / "local" / "sweep.json").read_text())
    assert doc["complete"] and len(doc["cases"]) == 4
    vals = [float(r["formation_rms_error_m"]) for r in ra if r["case"] == "2"]
    m = doc["cases"][2]["metrics"]["formation_rms_error_m"]
    assert m["mean"] == pytest.approx(np.mean(vals), rel=1e-12)
    assert m["ci95"][0] < m["mean"] < m["ci95"][1]
    figs = tmp_path / "local" / "figures"
    assert sorted(p.name for p in figs.iterdir()) == [
        "distributions.png", "vs_controller.hybrid.eps.png", "vs_controller.kind.png"]
    assert "| 2: eps=0.001, kind=hybrid | 5 | 5 | 0 | 0 | 0 | 0 |" in \
        (tmp_path / "local" / "REPORT.md").read_text()


def test_interrupt_then_resume_runs_everything_exactly_once(tmp_path):
    spec = _spec(tmp_path, SHORT.format(duration=1.0))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "hycosim.studies.cli", "sweep", str(spec),
                             "--out", str(out), "--workers", "2", "--no-figures"],
                            cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    wait_until(lambda: line_count(out / "runs.jsonl") >= 3 or proc.poll() is not None, 120)
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole process group
    rest = proc.communicate(timeout=60)[1]
    assert proc.returncode == 130, rest
    assert "interrupted by SIGINT:" in rest and "--resume" in rest
    stored = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    assert 3 <= len(stored) < 20
    with open(out / "runs.csv") as fh:
        assert len(list(csv.DictReader(fh))) == len(stored)  # the finished rows are kept
    assert not json.loads((out / "sweep.json").read_text())["complete"]
    # without --resume the directory is refused
    with pytest.raises(ParameterError, match=r"already holds \d+ runs.*--resume"):
        sweep.run_sweep(spec, out, executor=serial_pool, progress=False)
    res = sweep.run_sweep(spec, out, resume=True, workers=2, figures=False, progress=False)
    assert res.complete and not res.interrupted
    lines = (out / "runs.jsonl").read_text().splitlines()
    keys = [json.loads(x)["key"] for x in lines]
    assert len(keys) == 20 and len(set(keys)) == 20  # no run twice, none missing
    _, tasks = sweep.expand(sweep.load_spec(spec))
    assert set(keys) == {t["key"] for t in tasks}
    with open(out / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 20 and all(r["status"] == "ok" and r["formation_rms_error_m"]
                                   for r in rows)
    # a second resume has nothing to do
    again = sweep.run_sweep(spec, out, resume=True, executor=serial_pool, figures=False,
                            progress=False)
    assert again.done == 20 and len((out / "runs.jsonl").read_text().splitlines()) == 20


def test_failed_run_is_recorded_and_the_sweep_goes_on(tmp_path):
    text = ('base = "paper-noise"\nseeds = [1]\nmetrics = ["switches", "formation_rms_eror_m"]\n'
            '[set]\nduration = 0.1\n"plant.fmu" = "/nonexistent/quad.fmu"\n'
            '[vary]\n"plant.kind" = ["fmu", "python"]\n')
    res = sweep.run_sweep(_spec(tmp_path, text), tmp_path / "o", executor=serial_pool,
                          progress=False, keep_traces=True)
    bad, good = res.rows
    assert bad["status"] == "failed" and "/nonexistent/quad.fmu" in bad["error"]
    assert good["status"] == "ok" and good["constraint_violations"] == 0
    # --keep-traces: the finished run's trace and summary, none for the failed one
    kept = sorted(p.name for p in (tmp_path / "o" / "traces").iterdir())
    assert kept == [good["key"]]
    summary = json.loads((tmp_path / "o" / "traces" / good["key"] / "summary.json").read_text())
    assert sweep.flatten_summary(summary)["formation_rms_error_m"] == \
        good["formation_rms_error_m"]
    doc = json.loads((tmp_path / "o" / "sweep.json").read_text())
    assert doc["status"] == {"ok": 1, "lost-control": 0, "lost-formation": 0, "failed": 1,
                             "interrupted": 0}
    report = (tmp_path / "o" / "REPORT.md").read_text()
    assert "/nonexistent/quad.fmu" in report
    assert "Metrics in the spec that no run reported: formation_rms_eror_m." in report


def test_cli_errors(tmp_path, capsys):
    bad = _spec(tmp_path, 'base = "paper-noise"\n[vary]\n"controller.epss" = [1.0]\n')
    assert main(["sweep", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.splitlines()[0]
    assert err.startswith("hycosim sweep: error: case 0 (controller.epss=1.0): unknown "
                          "scenario key `controller.epss`")
    assert not (tmp_path / "o").exists()  # nothing ran, nothing written
    ok = _spec(tmp_path, 'base = "paper-noise"\n', "ok.toml")
    assert main(["sweep", str(ok), "--workers", "0"]) == 2
    assert capsys.readouterr().err.splitlines()[0] == \
        "hycosim sweep: error: `--workers` must be an int >= 1; got 0."
    assert main(["sweep", str(tmp_path / "none.toml")]) == 2
    assert "`spec` must be a built-in sweep (eps, fault-eta, monte-carlo, oscillator, " \
        "regime-bounds, regime-mismatch, regime-worst-case, ssp-vdp) or an existing TOML " \
        "file" in capsys.readouterr().err
    assert main(["sweep", "monte-carl"]) == 2
    assert "did you mean 'monte-carlo'" in capsys.readouterr().err


def test_an_interrupted_run_stops_the_sweep_and_is_not_stored(tmp_path):
    spec = _spec(tmp_path, 'base = "paper-noise"\nseeds = [1, 2, 3]\n[set]\nduration = 0.1\n')

    def stops_at_second(batches):
        first = sweep.run_task(batches[0][0])
        return contextlib.nullcontext(iter([[first], [{**first, "key": batches[1][0]["key"],
                                                       "status": "interrupted"}]]))

    res = sweep.run_sweep(spec, tmp_path / "o", executor=stops_at_second, progress=False)
    assert res.interrupted and (res.done, res.total) == (1, 3)
    assert len((tmp_path / "o" / "runs.jsonl").read_text().splitlines()) == 1
    res = sweep.run_sweep(spec, tmp_path / "o", executor=serial_pool, resume=True,
                          progress=False)
    assert res.complete and [r["seed"] for r in res.rows] == [1, 2, 3]


def test_progress_lines_count_on_from_the_resumed_runs(tmp_path, capsys):
    """The sweep reports through automaton.progress: in a log, a last line with the count."""
    spec = _spec(tmp_path, 'base = "paper-noise"\nseeds = [1, 2, 3]\n[set]\nduration = 0.1\n')
    sweep.run_sweep(spec, tmp_path / "o", executor=lambda b: serial_pool(b[:1]), figures=False)
    assert capsys.readouterr().err.splitlines()[-1].startswith("sweep spec: 1/3 runs")
    sweep.run_sweep(spec, tmp_path / "o", executor=serial_pool, resume=True, figures=False)
    last = capsys.readouterr().err.splitlines()[-1]
    assert last.startswith("sweep spec: 3/3 runs") and "case 0 seed 3: ok" in last


def test_batched_seeds_give_the_rows_of_separate_runs(tmp_path):
    """--batch runs a case's seeds as one fleet of independent copies: the same rows."""
    text = ('base = "paper-noise"\nseeds = [1, 2, 3, 4]\n[set]\nduration = 6.0\n'
            '[vary]\n"controller.hybrid.eps" = [0.0005, 0.001]\n')
    one = sweep.run_sweep(_spec(tmp_path, text), tmp_path / "a", executor=serial_pool,
                          progress=False, figures=False)
    many = sweep.run_sweep(_spec(tmp_path, text), tmp_path / "b", executor=serial_pool,
                           progress=False, figures=False, batch=3)
    key = (lambda r: r["key"])
    for a, b in zip(sorted(one.rows, key=key), sorted(many.rows, key=key), strict=True):
        assert a["key"] == b["key"] and a["status"] == b["status"] == "ok"
        for k, v in a.items():
            if isinstance(v, float) and not k.endswith("time_s"):
                assert b[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k
    assert sweep.batches([{"case": c} for c in (0, 0, 0, 0, 1, 1)], 3) == \
        [[{"case": 0}] * 3, [{"case": 0}], [{"case": 1}] * 2]
