"""Portability: every command without ``fcntl`` (as on Windows), the declared platforms."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import tomllib

import pytest

from tests.helpers import ROOT

#: Run in a fresh interpreter where ``import fcntl`` fails as it does on Windows; the study
#: is its quick form (the same code paths as the full study, figures and report included;
#: a shorter flight would end before the disturbances' onset and leave nothing to plot).
_SCRIPT = textwrap.dedent("""
    import sys
    sys.modules["fcntl"] = None  # `import fcntl` raises ImportError, as on Windows
    import importlib, json
    from pathlib import Path
    from hycosim.studies import cli
    for module in cli._COMMANDS.values():
        importlib.import_module(module)
    out = Path(sys.argv[1])
    (out / "sweep.toml").write_text('base = "paper-nominal"\\nseeds = [1]\\n'
                                    '[set]\\nduration = 0.2\\n')
    rc = {
        "run": cli.main(["run", "paper-noise", "--duration", "0.2", "--no-figures",
                         "--out", str(out / "run")]),
        "sweep": cli.main(["sweep", str(out / "sweep.toml"), "--workers", "1",
                           "--no-figures", "--out", str(out / "sweep")]),
        "study": cli.main(["study", "paper", "--quick", "--out", str(out / "study")]),
        "stability": cli.main(["stability", "--topology", "ring", "--agents", "5",
                               "--out", str(out / "stability")]),
    }
    print(json.dumps(rc))
""")


def test_every_command_runs_without_fcntl(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get(
        "PYTHONPATH", "")])}
    p = subprocess.run([sys.executable, "-c", _SCRIPT, str(tmp_path)], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert json.loads(p.stdout.strip().splitlines()[-1]) == \
        {"run": 0, "sweep": 0, "study": 0, "stability": 0}
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] == "ok"
    assert len((tmp_path / "sweep" / "runs.jsonl").read_text().splitlines()) == 1
    assert (tmp_path / "study" / "claims.json").is_file()
    assert (tmp_path / "stability" / "report.md").is_file()


def test_output_folders_lock_through_filelock_not_fcntl():
    """No module of the project imports fcntl (filelock picks flock or msvcrt)."""
    hits = [str(p.relative_to(ROOT)) for d in ("automaton", "components", "fmus", "studies")
            for p in (ROOT / d).rglob("*.py") if "import fcntl" in p.read_text()]
    assert hits == []


def test_pyproject_names_the_platforms_and_pythons_it_supports():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    cls = set(meta["classifiers"])
    assert {"Operating System :: POSIX :: Linux", "Operating System :: MacOS",
            "Operating System :: Microsoft :: Windows"} <= cls
    low = int(meta["requires-python"].removeprefix(">=3."))
    pythons = sorted(int(c.rsplit(".", 1)[1]) for c in cls
                     if c.startswith("Programming Language :: Python :: 3."))
    assert pythons == list(range(low, pythons[-1] + 1)) and sys.version_info[:2] >= (3, low)
    assert any(d.startswith("filelock") for d in meta["dependencies"])


@pytest.mark.parametrize("status", ["c", "numpy"])
def test_the_kernel_notice_and_the_summary_field(tmp_path, monkeypatch, capsys, status):
    """Without a C compiler a run says so in one line and summary.json records it."""
    import hycosim.automaton.native as native
    from hycosim.studies.cli import main

    if status == "numpy":  # what a machine without a compiler sees: every build fails
        for table in ("_LOADED", "_STATUS", "_COMPILERS"):
            monkeypatch.setattr(native, table, {})
        monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert main(["run", "paper-nominal", "--duration", "0.1", "--no-figures", "--out",
                 str(tmp_path / "r")]) == 0
    err = capsys.readouterr().err
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["kernels"] == status
    notice = [line for line in err.splitlines() if "notice" in line]
    if status == "c":
        assert notice == []
    else:
        assert len(notice) == 1 and notice[0].startswith(
            "hycosim run: notice: the compiled kernels were not used (") and \
            notice[0].endswith("); the numpy paths ran, several times slower.")
