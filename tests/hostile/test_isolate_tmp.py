"""``hycosim run --isolate`` whose FMU kills its child leaves nothing in the temporary
folder: the child unpacks its FMUs (one per agent) into a folder the parent removes
however the child ends (before: one extracted FMU per agent was left each time)
(issue 35)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.hostile.test_run import _scenario

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.skipif(not sys.platform.startswith("linux"),
                    reason="the crashing test FMU is built on Linux only")
@pytest.mark.parametrize("mode", [1, 4])  # a segfault, exit(3)
def test_an_isolated_run_whose_fmu_kills_its_child_leaves_no_temporary_files(crasher,
                                                                             tmp_path, mode):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    p = subprocess.run([sys.executable, "-m", "hycosim.studies.cli", "run",
                        str(_scenario(tmp_path, crasher, mode)), "--isolate", "--no-figures",
                        "--out", str(tmp_path / "o")], cwd=ROOT, capture_output=True,
                       text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(ROOT), "TMPDIR": str(tmp)})
    assert p.returncode == 1, p.stderr
    assert sorted(x.name for x in tmp.iterdir()) == []
