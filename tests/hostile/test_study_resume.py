"""``hycosim study paper --resume`` and a folder holding an interrupted study: what is
refused, with which message, before anything runs (issue 35)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hycosim.studies.cli import main
from hycosim.studies.paper import study


def _interrupted(out: Path, **options) -> Path:
    """A folder as an interrupted study leaves it: its record, one sweep row stored."""
    book = out / study.WORK / study.BOOK
    book.mkdir(parents=True)
    opts = {"quick": True, "duration": 8.0, "fault": "quick", "set": {}, **options}
    (book / "study.json").write_text(json.dumps({"options": opts, "force": False}))
    (out / study.WORK / "sweeps" / "a").mkdir(parents=True)
    (out / study.WORK / "sweeps" / "a" / "runs.jsonl").write_text('{"key": "k"}\n')
    return out


def _err(capsys) -> list[str]:
    return capsys.readouterr().err.splitlines()


def test_resume_without_an_interrupted_study_is_refused(tmp_path, capsys):
    assert main(["study", "paper", "--resume", "--out", str(tmp_path / "o")]) == 2
    assert _err(capsys) == [
        f"hycosim study: error: `--resume`: `--out` {str(tmp_path / 'o')!r} holds no "
        f"interrupted study to finish (no .study-resume there); run the study without "
        f"--resume."]
    assert not (tmp_path / "o").exists()  # nothing left behind


def test_an_interrupted_study_is_refused_without_resume_or_force(tmp_path, capsys):
    out = _interrupted(tmp_path / "o")
    assert main(["study", "paper", "--quick", "--out", str(out)]) == 2
    assert _err(capsys) == [
        f"hycosim study: error: `--out` {str(out)!r} holds an interrupted study (1 runs and 0 "
        f"fault envelope runs finished in .study-resume); pass --resume to finish it, or "
        f"--force to start anew."]
    assert (out / study.WORK / "sweeps" / "a" / "runs.jsonl").is_file()  # kept


@pytest.mark.parametrize("args, line", [
    (["--duration", "9"], "`--duration` must be the interrupted study's (8.0) or left out; "
                          "got 9.0."),
    (["--set", "reference.altitude=2"], "`--set` must be the interrupted study's ({}) or left "
                                        "out; got {'reference.altitude': 2}."),
    (["--fault", "study"], "`--fault` must be the interrupted study's ('quick') or left out; "
                           "got 'study'."),
])
def test_resume_refuses_options_other_than_the_interrupted_studys(tmp_path, capsys, args,
                                                                   line):
    out = _interrupted(tmp_path / "o")
    assert main(["study", "paper", "--resume", *args, "--out", str(out)]) == 2
    assert _err(capsys) == [f"hycosim study: error: `--resume`: {line}"]


def test_resume_of_a_full_study_refuses_quick(tmp_path, capsys):
    out = _interrupted(tmp_path / "o", quick=False, fault="study")
    assert main(["study", "paper", "--resume", "--quick", "--out", str(out)]) == 2
    assert _err(capsys) == ["hycosim study: error: `--resume`: `--quick` must be the "
                            "interrupted study's (False) or left out; got True."]


def test_a_damaged_record_is_one_line(tmp_path, capsys):
    out = _interrupted(tmp_path / "o")
    (out / study.WORK / study.BOOK / "study.json").write_bytes(b"\xff{")
    assert main(["study", "paper", "--resume", "--out", str(out)]) == 2
    assert _err(capsys) == [
        f"hycosim study: error: `--out` {str(out)!r}: the record of its interrupted study "
        f"(.study-resume/.book/study.json) is damaged; pass --force to start the study anew."]


@pytest.mark.parametrize("name", ["fault", "tune"])
def test_resume_is_the_paper_studys_only(tmp_path, capsys, name):
    assert main(["study", name, "--resume", "--out", str(tmp_path / "o")]) == 2
    assert _err(capsys) == [f"hycosim study: error: `--resume` is not supported by `study "
                            f"{name}` (it finishes an interrupted `study paper`); drop it."]


def test_force_starts_an_interrupted_study_anew(tmp_path, monkeypatch):
    """``--force`` drops the interrupted study's work: the new study starts from its own
    record alone, and resumes (``resume``) nothing."""
    out = _interrupted(tmp_path / "o")
    seen = {}

    def run(staging, *args, resume=False, **kw):
        seen["files"] = sorted(str(p.relative_to(staging)) for p in staging.rglob("*"))
        seen["resume"] = resume
        return []

    monkeypatch.setattr(study, "_run_study", run)
    assert study.run_study(out, 8.0, force=True, quick=True) == []
    assert seen == {"files": [".book", ".book/study.json"], "resume": False}
    assert not (out / study.WORK).exists()  # committed: the work folder is gone
