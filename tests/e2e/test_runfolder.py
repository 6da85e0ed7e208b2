"""Runs that keep what they ran (D25): the run folder's scenario.toml and provenance, paths
relative to the scenario file, topology files that fix the agents, --set, new folders."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hycosim.automaton import Trace
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies import version
from hycosim.studies.cli import main
from hycosim.studies.scenario import dump_scenario, load_scenario, parse_set


def _same_trace(a: Path, b: Path) -> None:
    ta, tb = Trace.load_npz(a / "trace.npz"), Trace.load_npz(b / "trace.npz")
    assert np.array_equal(ta.t, tb.t)
    assert sorted(ta.signals) == sorted(tb.signals)
    for k in ta.signals:
        assert np.array_equal(ta[k], tb[k], equal_nan=True), k  # bit for bit


def test_a_run_folder_reproduces_its_run_bit_for_bit(tmp_path, capsys):
    first, again = tmp_path / "first", tmp_path / "again"
    argv = ["run", "paper-noise", "--duration", "1", "--seed", "3", "--set",
            "controller.hybrid.eps=0.001", "--set", "formation.k2=2.5", "--no-figures", "--out",
            str(first)]
    assert main(argv) == 0
    s = json.loads((first / "summary.json").read_text())
    prov = s["provenance"]
    assert prov["hycosim"] == version() and prov["command"] == "hycosim " + " ".join(argv[:-1]) \
        + f" {first}"
    assert set(prov) == {"hycosim", "command", "date", "python", "platform"}
    sc = load_scenario(first / "scenario.toml")
    assert (sc.seed, sc.duration, sc.controller.hybrid.eps, sc.formation.k2) == \
        (3, 1.0, 0.001, 2.5)
    assert main(["run", str(first / "scenario.toml"), "--no-figures", "--out", str(again)]) == 0
    _same_trace(first, again)
    assert (again / "scenario.toml").read_text() == (first / "scenario.toml").read_text()


@pytest.mark.parametrize("name", ["paper-nominal", "paper-fault", "paper-maneuver"])
def test_the_scenario_toml_loads_back_to_the_same_scenario(tmp_path, name):
    sc = load_scenario(name, {"fault[0].eta": 0.8} if name == "paper-fault" else {})
    (tmp_path / "s.toml").write_text(dump_scenario(sc))
    back = load_scenario(tmp_path / "s.toml")
    assert replace(back, source="") == replace(sc, source="")


def _csv(path: Path, n: int) -> Path:
    """A ring of ``n`` nodes as an adjacency CSV with a header of ids."""
    ids = [f"uav{i + 1}" for i in range(n)]
    rows = [",".join(ids)] + [",".join("1" if abs(i - j) in (1, n - 1) else "0"
                                       for j in range(n)) for i in range(n)]
    path.write_text("\n".join(rows) + "\n")
    return path


def _offsets(n: int) -> str:
    return "[" + ", ".join(f"[{-float(i)}, 0.0, 0.0]" for i in range(n)) + "]"


def test_a_scenario_in_another_folder_runs_from_any_working_folder(tmp_path, monkeypatch):
    from hycosim.fmus.build import build_fmu

    home = tmp_path / "project" / "scenarios"
    home.mkdir(parents=True)
    (home / "graphs").mkdir()
    _csv(home / "graphs" / "ring4.csv", 4)
    shutil.copy(build_fmu(2, tmp_path / "build"), home / "plant.fmu")
    (home / "mine.toml").write_text(f'name = "mine"\nduration = 0.1\n[formation]\n'
                                    f'topology = "graphs/ring4.csv"\noffsets = {_offsets(4)}\n'
                                    f'[plant]\nkind = "fmu"\nfmu = "plant.fmu"\n')
    outs = []
    for cwd in (tmp_path, home / "graphs"):
        monkeypatch.chdir(cwd)
        rel = os.path.relpath(home / "mine.toml", cwd)
        out = tmp_path / f"out-{len(outs)}"
        assert main(["run", rel, "--no-figures", "--out", str(out)]) == 0
        s = json.loads((out / "summary.json").read_text())
        assert s["plant"] == "fmu:plant.fmu" and s["agents"] == 4
        sc = load_scenario(out / "scenario.toml")
        assert sc.plant.fmu == str(home / "plant.fmu")
        assert sc.formation.topology == str(home / "graphs" / "ring4.csv")
        outs.append(out)
    _same_trace(*outs)


def test_override_paths_are_relative_to_the_working_folder(tmp_path, monkeypatch):
    _csv(tmp_path / "ring5.csv", 5)
    monkeypatch.chdir(tmp_path)
    sc = load_scenario("paper-nominal", {"formation.topology": "ring5.csv",
                                         "formation.offsets": [[0.0, 0.0, 0.0]] * 5})
    assert sc.formation.topology == str(tmp_path / "ring5.csv")
    assert sc.formation.agents == 5


def test_a_topology_file_fixes_the_number_of_agents(tmp_path):
    _csv(tmp_path / "ring6.csv", 6)
    base = 'topology = "ring6.csv"\n'
    (tmp_path / "ok.toml").write_text(f"[formation]\n{base}offsets = {_offsets(6)}\n")
    assert load_scenario(tmp_path / "ok.toml").formation.agents == 6
    (tmp_path / "both.toml").write_text(f"[formation]\n{base}agents = 6\n"
                                        f"offsets = {_offsets(6)}\n")
    assert load_scenario(tmp_path / "both.toml").formation.agents == 6
    (tmp_path / "bad.toml").write_text(f"[formation]\n{base}agents = 4\n"
                                       f"offsets = {_offsets(4)}\n")
    with pytest.raises(ParameterError, match=r"scenario key `formation.agents` = 4 disagrees "
                                             r"with the topology file '.*ring6.csv', which has 6 "
                                             r"nodes; drop `formation.agents`"):
        load_scenario(tmp_path / "bad.toml")
    (tmp_path / "nooff.toml").write_text(f"[formation]\n{base}")
    with pytest.raises(ParameterError, match=r"`formation.offsets` must be 6 rows of 3 numbers "
                                             r"\(one per node of the topology file "
                                             r"'.*ring6.csv'\); got"):
        load_scenario(tmp_path / "nooff.toml")
    with pytest.raises(ParameterError, match=r"scenario key `formation.topology`: `topology` "
                                             r"file '.*missing.csv' does not exist"):
        load_scenario("paper-nominal", {"formation.topology": str(tmp_path / "missing.csv")})


def test_parse_set_reads_toml_values_and_strings():
    assert parse_set(["controller.hybrid.eps=0.001", "formation.leaders=[0, 2]", "seed = 4",
                      "formation.topology=my graph.csv", "controller.offset_free=true",
                      "name=\"a=b\""]) == \
        {"controller.hybrid.eps": 0.001, "formation.leaders": [0, 2], "seed": 4,
         "formation.topology": "my graph.csv", "controller.offset_free": True, "name": "a=b"}
    for bad in ("controller.hybrid.eps", "=1"):
        with pytest.raises(ParameterError, match=r"`--set` must be KEY=VALUE \(e.g. "
                                                 rf"controller.hybrid.eps=0.001\); got '{bad}'"):
            parse_set([bad])


def test_set_on_the_command_line_names_a_wrong_key(tmp_path, capsys):
    rc = main(["run", "paper-fault", "--set", "fault[0].eta=0.8", "--set", "fault.t_start=1.5",
               "--duration", "0.1", "--no-figures", "--out", str(tmp_path / "f")])
    assert rc == 0
    sc = load_scenario(tmp_path / "f" / "scenario.toml")
    assert [(f.eta, f.t_start) for f in sc.fault] == [(0.8, 1.5)]
    capsys.readouterr()
    for item, msg in (("controller.epz=1", "unknown scenario key `controller.epz` (did you mean "
                                           "'hybrid.eps'?)"),
                      ("controller.hybrid.eps=-1", "scenario key `controller.hybrid.eps` must be > "
                                                   "0; got -1.0."),
                      ("fault[3].eta=0.5", "scenario key `fault[3].eta`: the fault index must "
                                           "be in [0, 0]; got 3.")):
        assert main(["run", "paper-fault", "--set", item, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("hycosim run: error: ") and msg in err, err
    assert not (tmp_path / "x").exists()  # bad input: nothing written


def test_runs_without_out_get_new_folders_and_latest_points_at_the_last(tmp_path, monkeypatch,
                                                                        capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "paper-nominal"]) == 0
    assert main(["run", "paper-nominal"]) == 0
    written = [line.removeprefix("written to ") for line in capsys.readouterr().out.splitlines()
               if line.startswith("written to ")]
    assert len(written) == 2 and written[0] != written[1]
    for w in written:
        assert Path(w).parent == Path("runs") and Path(w).name.startswith("paper-nominal-")
        assert json.loads((tmp_path / w / "summary.json").read_text())["status"] == "ok"
    latest = tmp_path / "runs" / "latest"
    assert latest.is_symlink() and latest.resolve() == (tmp_path / written[1]).resolve()


def test_a_real_latest_folder_is_left_alone(tmp_path, monkeypatch):
    from hycosim.studies.output import link_latest, new_run_folder

    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs" / "latest").mkdir(parents=True)
    (tmp_path / "runs" / "latest" / "mine.txt").write_text("kept")
    a, b = new_run_folder("x y/z"), new_run_folder("x y/z")
    assert a.name.startswith("x_y_z-") and b.name == f"{a.name}-2"
    assert link_latest(b) is None and (tmp_path / "runs" / "latest" / "mine.txt").is_file()


def test_version_option(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"hycosim {version()}\n"


def test_bad_input_found_after_the_folder_was_made_leaves_no_folder(tmp_path, monkeypatch,
                                                                    capsys, quadrotor_fmus):
    """The FMU's mapping is checked while the diagram is built, after the run folder was
    made: the new folder (and its lock file) goes again; a folder that was there stays,
    without a lock file."""
    monkeypatch.chdir(tmp_path)
    bad = ["--plant", str(quadrotor_fmus[2]), "--set", 'plant.fmu_thrusts=["X1","T2","T3","T4"]',
           "--no-figures"]
    msg = "scenario key `plant.fmu_thrusts`: the FMU 'quadrotor-fmi2.fmu' has no input 'X1'"
    mine = tmp_path / "mine"
    mine.mkdir()
    for out in ([], ["--out", str(tmp_path / "new" / "out")], ["--out", str(mine)]):
        assert main(["run", "paper-nominal", *bad, *out]) == 2
        assert msg in capsys.readouterr().err
    assert [p.name for p in (tmp_path / "runs").iterdir()] == []
    assert not (tmp_path / "new" / "out").exists() and (tmp_path / "new").is_dir()
    assert mine.is_dir() and list(mine.iterdir()) == []
    # the same mapping done right runs into the folder that was refused before
    assert main(["run", "paper-nominal", "--plant", str(quadrotor_fmus[2]), "--duration", "0.1",
                 "--no-figures", "--out", str(mine)]) == 0


def test_an_output_folder_discards_only_what_it_created(tmp_path):
    from hycosim.studies.output import LOCK_NAME, OutputDir

    class Bad(Exception):
        pass

    new = tmp_path / "new"
    with pytest.raises(Bad), OutputDir(new, ["a"]):
        raise Bad
    assert not new.exists()
    old = tmp_path / "old"
    old.mkdir()
    (old / LOCK_NAME).write_text("")  # an earlier command's lock file stays
    with pytest.raises(Bad), OutputDir(old, ["a"]):
        raise Bad
    assert sorted(p.name for p in old.iterdir()) == [LOCK_NAME]
    with pytest.raises(Bad), OutputDir(new, ["a"]) as out:  # something else came in: kept
        (out.path / "other.txt").write_text("x")
        raise Bad
    assert sorted(p.name for p in new.iterdir()) == [LOCK_NAME, "other.txt"]
