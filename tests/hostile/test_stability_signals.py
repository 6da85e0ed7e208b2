"""``hycosim stability`` answers SIGTERM within seconds while LAPACK computes the dense
spectrum of a large graph (the analysis runs in a thread of its own; before, the process
stayed deaf until the call returned, minutes later) (issue 35)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers import wait_until

ROOT = Path(__file__).resolve().parents[2]


def _rss_mib(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads Linux /proc")
# It ended in SIGSEGV one run in three (a join interrupted by the signal marked the LAPACK
# thread as stopped, so the interpreter was finalised beside it): studies.stability_report
# waits on an event of its own now.
def test_sigterm_ends_stability_within_5_s_in_a_long_lapack_call(tmp_path):
    out = tmp_path / "o"
    # 7000 agents: the dense G is 374 MiB; with its copies (1.1 GiB, inside the limit) in
    # LAPACK's eigenvalue routine for a minute or more
    p = subprocess.Popen([sys.executable, "-m", "hycosim.studies.cli", "stability",
                          "--topology", "ring", "--agents", "7000", "--out", str(out)],
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT),
                                        "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"},
                         stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    wait_until(lambda: p.poll() is not None or _rss_mib(p.pid) > 1050, 120,
               "the dense eigenvalue problem under way")
    assert p.poll() is None, p.communicate()
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    err = p.communicate(timeout=120)[1]
    assert time.monotonic() - t0 < 5.0, err
    assert p.returncode == 143, err
    assert err.strip().splitlines()[-1] == "hycosim stability: interrupted by SIGTERM; nothing " \
                                           "written"
    assert not out.exists()
