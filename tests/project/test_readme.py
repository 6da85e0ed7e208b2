"""The README's examples run as written: every ``python`` code block of README.md (and of
docs/blocks.md) runs in a fresh interpreter in an empty folder, and prints what the text
says it prints."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import ROOT

_BLOCK = re.compile(r"^```python\n(.*?)^```", re.M | re.S)


def _blocks(page: str) -> list[str]:
    return _BLOCK.findall((ROOT / page).read_text())


def _run(code: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True,
                          text=True, timeout=600, env=env)


def test_the_readme_has_its_examples_and_the_ci_block_first():
    text = (ROOT / "README.md").read_text()
    assert len(_blocks("README.md")) == 2
    # .ci/run reads the first block: exactly two commands, before any other code
    ci = text.index("<!-- ci:commands -->")
    assert ci < text.index("```python")
    cmds = [ln for ln in text[ci:text.index("<!-- /ci:commands -->")].splitlines()[1:]
            if ln and not ln.startswith("```")]
    assert len(cmds) == 2 and cmds[1] == ".venv/bin/python -m pytest"
    assert len(_blocks("README.md")[0].strip().splitlines()) <= 15


def test_the_diagram_example(tmp_path):
    r = _run(_blocks("README.md")[0], tmp_path)
    assert r.returncode == 0, r.stderr
    pos = float(re.search(r"position at 20 s: (\S+)", r.stdout).group(1))
    assert abs(pos - 1.0) < 0.01  # the PID's integral action removes the offset
    assert (tmp_path / "loop.svg").read_text().rstrip().endswith("</svg>")
    assert (tmp_path / "loop.png").read_bytes()[:4] == b"\x89PNG"


def test_the_two_fmu_example(tmp_path):
    if not any(shutil.which(c) for c in (os.environ.get("CC") or "cc", "gcc")):
        pytest.skip("no C compiler to build the FMUs")
    r = _run(_blocks("README.md")[1], tmp_path)
    assert r.returncode == 0, r.stderr
    x = float(re.search(r"crane at 10 s: (\S+) m", r.stdout).group(1))
    # the static equilibrium of the loop: k x = f + 0.25, f = 2 (1 - y1), y1 = x + 0.1 f
    assert abs(x - 2.3 / 6.8) < 2e-3
    assert "0.3381 m" in (ROOT / "README.md").read_text()  # what the README says it prints
    assert r.stdout.strip().endswith(f"{x:.4f} m") and f"{x:.4f}" == "0.3381"


def test_the_blocks_page_example(tmp_path):
    (code,) = _blocks("docs/blocks.md")
    r = _run(code + "\nprint(trace.labels['cart.out'])\n", tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "['cart.pos', 'cart.vel']"
