"""A user's model (studies.model) whose block never returns from ``do_step``: SIGTERM or
SIGINT to ``hycosim run MODEL`` ends it within 5 s with the trace to its last completed
step and an ``interrupted`` summary naming the block, as an FMU hung in doStep gets
(issue 35)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import wait_until

ROOT = Path(__file__).resolve().parents[2]

MODEL = '''
"""A counter that hangs in do_step from t = 0.05 s (it writes hung.txt first)."""
import threading
from pathlib import Path

import numpy as np
from hycosim.automaton import Block, Diagram

DT = 0.01
DURATION = 10.0
RECORD = {"n": "count.y"}


class Count(Block):
    def __init__(self):
        super().__init__("count", outputs={"y": 1})

    def initialize(self, t0):
        self.y["y"] = np.zeros(1)

    def do_step(self, t, h):
        if t >= 0.05 - 1e-9:
            Path(__file__).with_name("hung.txt").write_text("hung")
            threading.Event().wait()  # never returns (a signal's handler runs, then waits on)
        self.y["y"] = self.y["y"] + 1.0


def build(params):
    return Diagram([Count()])
'''


@pytest.mark.skipif(os.name != "posix", reason="POSIX signals")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_model_hung_in_do_step_ends_within_5_s_with_its_partial_trace(tmp_path, sig):
    from hycosim.automaton import Trace

    model, out = tmp_path / "hang.py", tmp_path / "o"
    model.write_text(MODEL)
    p = subprocess.Popen([sys.executable, "-m", "hycosim.studies.cli", "run", str(model),
                          "--no-figures", "--out", str(out)], cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, stderr=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True)
    wait_until(lambda: p.poll() is not None or (tmp_path / "hung.txt").exists(), 120,
               "the model hung in do_step")
    assert p.poll() is None, p.communicate()
    t0 = time.monotonic()
    p.send_signal(sig)
    err = p.communicate(timeout=60)[1]
    assert time.monotonic() - t0 < 5.0
    assert p.returncode == 128 + sig, err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["end"]["reason"] == "no return"
    assert s["end"]["block"] == "count" and "block 'count' did not return" in \
        s["error"]["message"]
    tr = Trace.load_npz(out / "trace.npz")
    # the samples of the steps before the hung one: t = 0 .. 0.05, the counter 0 .. 5
    assert tr.t[-1] == pytest.approx(0.05) and s["t_reached"] == pytest.approx(0.05)
    assert np.array_equal(tr["n"][:, 0], np.arange(6.0))
    assert err.strip().splitlines()[-1].startswith(f"hycosim run: interrupted by {sig.name} ")
