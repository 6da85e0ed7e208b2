"""``hycosim run-ssp`` with an FMU that calls ``exit(3)`` in doStep, without ``--isolate``:
a failed run with exit 1, its partial trace and a failed summary naming the block, as
``hycosim run`` gives (3 is not run-ssp's to give; before, it exited 3 with nothing
written) (issue 35)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.hostile.test_run import _ssp

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.skipif(not sys.platform.startswith("linux"),
                    reason="the crashing test FMU is built on Linux only")
def test_an_fmu_calling_exit_3_in_run_ssp_is_a_failed_run_and_exit_1(crasher, tmp_path):
    from hycosim.automaton import Trace

    out = tmp_path / "o"
    ssp = _ssp(tmp_path, crasher, "exit3", crash_time=0.05, crash_mode=4.0)
    p = subprocess.run([sys.executable, "-m", "hycosim.studies.cli", "run-ssp", str(ssp),
                        "--step", "0.01", "--out", str(out)], cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 1, p.stderr
    assert p.stderr.strip().splitlines()[-1] == (
        f"hycosim run-ssp: failed: block 'q' called exit(3) during its call, which would have "
        f"ended hycosim with that code (partial trace to t = 0.05 s in {out})")
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and s["error"]["exit_status"] == 3
    assert s["error"]["block"] == "q" and s["t_reached"] == pytest.approx(0.05)
    tr = Trace.load_npz(out / "trace.npz")
    assert tr.t[-1] == pytest.approx(0.05) and np.all(np.isfinite(tr["q.x"]))
    assert not list(out.glob(".staging-*"))
