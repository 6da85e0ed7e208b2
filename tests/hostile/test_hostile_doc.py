"""docs/hostile.md names real tests: every ``tests/<room>/test_x.py::test_name`` it gives is a
test function of that file, and every case row has one, or says why it has none."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "hostile.md"


def _tests(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {n.name for n in ast.walk(tree)
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
            and n.name.startswith("test_")}


def test_every_test_the_hostile_cases_name_exists():
    named = re.findall(r"`(tests/[\w/]*test_\w+\.py)::(test_\w+)`", DOC.read_text())
    assert len(named) > 80  # the list of every case probed
    missing = []
    for file, test in named:
        path = ROOT / file
        if not (path.is_file() and test in _tests(path)):
            missing.append(f"{file}::{test}" + ("" if path.is_file() else " (no such file)"))
    assert not missing, missing


def test_every_case_row_names_a_test():
    rows = [line for line in DOC.read_text().splitlines()
            if line.startswith("| ") and not line.startswith(("| Case", "|---"))]
    assert rows
    bare = [r for r in rows if "::test_" not in r.rsplit("|", 2)[-2]]
    assert not bare, bare
