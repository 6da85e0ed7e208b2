"""``hycosim fmu build MODEL``: every model the repository ships builds from the command line
(``--list`` names them), each FMU is what its variable table says, and a misspelt model or an
FMI version the model cannot have is one line and exit 2."""

from __future__ import annotations

import zipfile

import pytest
from hycosim.fmus.models import MODELS
from hycosim.studies.cli import main


def test_list_names_every_model(capsys):
    assert main(["fmu", "build", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == sorted(MODELS)
    assert any(ln.startswith("timer") and "(model exchange)" in ln for ln in lines)


@pytest.mark.parametrize("argv, match", [
    (["fmu", "build", "crain"], r"unknown model 'crain' \(did you mean 'crane'\?\)"),
    (["fmu", "build", "timer", "--fmi", "1"], r"'timer' is model exchange only"),
])
def test_bad_models_are_one_line_and_exit_2(argv, match, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    import re

    assert re.search(match, err), err
    assert list(tmp_path.iterdir()) == []


def test_every_model_builds_and_matches_its_variable_table(tmp_path, capsys):
    fmpy = pytest.importorskip("fmpy")
    assert main(["fmu", "build", "all", "--fmi", "3", "--out", str(tmp_path)]) == 0
    paths = capsys.readouterr().out.split()
    assert sorted(p.rsplit("/", 1)[-1] for p in paths) == [f"{n}-fmi3.fmu" for n in
                                                          sorted(MODELS)]
    for name, spec in MODELS.items():
        path = tmp_path / f"{name}-fmi3.fmu"
        md = fmpy.read_model_description(str(path))
        assert md.modelName == name
        assert (md.coSimulation is not None, md.modelExchange is not None) == (spec.cs, spec.me)
        got = {v.name for v in md.modelVariables}
        assert {v.name for v in spec.variables} <= got, name
        assert zipfile.ZipFile(path).testzip() is None
    # FMI 2.0 of a model exchange model, and the default (the quadrotor, FMI 2 and 3)
    assert main(["fmu", "build", "vdp", "--fmi", "2", "--out", str(tmp_path)]) == 0
    assert fmpy.read_model_description(str(tmp_path / "vdp-fmi2.fmu")).modelExchange
    assert main(["fmu", "build", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out.split()
    assert [p.rsplit("/", 1)[-1] for p in out[-2:]] == ["quadrotor-fmi2.fmu",
                                                         "quadrotor-fmi3.fmu"]
