"""The docs stand alone: the Sphinx build passes with warnings as errors, every
tutorial script runs, and every file the README and the docs refer to is in
the repository (nothing points outside it)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import ROOT

DOCS = ROOT / "docs"
PAGES = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
TUTORIALS = sorted((DOCS / "tutorials").glob("*.py"))


def _run(*args, timeout=300):
    return subprocess.run([sys.executable, *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


def test_sphinx_builds_the_docs_with_warnings_as_errors(tmp_path):
    pytest.importorskip("sphinx")
    pytest.importorskip("numpydoc")
    pytest.importorskip("myst_parser")
    r = _run("-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", DOCS, tmp_path)
    assert r.returncode == 0, r.stderr
    api = (tmp_path / "api.html").read_text()
    for name in ("hycosim.automaton.trace.Trace.save_mat", "hycosim.automaton.blocks.UnitDelay",
                 "hycosim.components.quadrotor.fmu_fleet.check_hover_trim"):
        assert f'id="{name}"' in api, name
    model = (tmp_path / "model.html").read_text()
    assert all(f"\\tag{{{n}}}" in model for n in (6, 9, 12, 17, 18, 20, 21, 47, 55))


def test_every_module_is_in_the_api_reference():
    api = (DOCS / "api.md").read_text()
    listed = set(re.findall(r"\.\. automodule:: (\S+)", api))
    # these import pythonfmu, which the docs do not need
    skip = {"hycosim.fmus.pythonfmu.quadrotor_py",
            "hycosim.studies.fmu_templates.attitude_controller"}
    for pkg in ("automaton", "components", "studies", "fmus"):
        for p in (ROOT / pkg).rglob("*.py"):
            rel = p.relative_to(ROOT).with_suffix("")
            if rel.name == "__init__" or rel.parts[1] in ("benchmarks", "examples"):
                continue
            mod = ".".join(("hycosim", *rel.parts))
            assert mod in listed or mod in skip, f"{mod} is not in docs/api.md"


def _check_swap_fmu(out: Path, stdout: str) -> None:
    lines = stdout.splitlines()
    assert lines[0].startswith("caught: scenario key `plant.m`: fed the hover thrust")
    diff = float(re.search(r"largest state difference to the Python plant (\S+)",
                           stdout).group(1))
    assert diff < 1e-12  # the exported plant is our model: same numbers
    assert len(list(out.rglob("swap-trace.mat"))) == 1
    assert len(list(out.rglob("swap-trace.csv"))) == 1


def _check_stability_report(out: Path, stdout: str) -> None:
    assert "STABLE" in stdout and "a common quadratic Lyapunov function exists" in stdout
    # Independent check: the eigenvalues of A_HS solve lambda^2 + k2 g lambda + k1 g = 0 for
    # each eigenvalue g of G = D - A + L (eq. 57), here k1 = 1, k2 = 2 and L = e0 e0'.
    (csv,) = out.rglob("arrow.csv")
    A = np.loadtxt(csv, delimiter=",")
    G = np.diag(A.sum(axis=1)) - A
    G[0, 0] += 1.0
    lam = [np.roots([1.0, 2.0 * g, g]) for g in np.linalg.eigvalsh(G)]
    expect = max(float(np.max(v.real)) for v in lam)
    got = float(re.search(r"max Re eig\(A_HS\) = (\S+)", stdout).group(1))
    assert abs(got - expect) < 1e-4
    assert len(list(out.rglob("report.md"))) == 1


#: What each tutorial must print or write, beyond running without error.
def _check_mpc_switch(tmp, out):
    assert "max |du| = 0.800 N" in out and "x(10 s) = 0.0000 m" in out, out


def _check_fast_block(out: Path, stdout: str) -> None:
    res = json.loads(stdout)
    # The same operations in the same order: C and numpy agree exactly, and the
    # filters settle on the clipped input.
    assert res["max_abs_difference_c_vs_numpy"] == 0.0
    assert res["settled_error"] < 1e-12


_TUTORIAL_CHECKS = {"swap_fmu.py": (_check_swap_fmu, "pythonfmu"),
                    "mpc_switch.py": (_check_mpc_switch, None),
                    "fast_block.py": (_check_fast_block, None),
                    "stability_report.py": (_check_stability_report, "cvxpy")}


@pytest.mark.parametrize("script", TUTORIALS, ids=lambda p: p.name)
def test_every_tutorial_script_runs(script, tmp_path):
    """Run as a user would, from the root with no arguments; temporary output goes under
    ``tmp_path`` (TMPDIR)."""
    check, needs = _TUTORIAL_CHECKS.get(script.name, (None, None))
    if needs:
        pytest.importorskip(needs)
    env = {**os.environ, "TMPDIR": str(tmp_path), "MPLBACKEND": "Agg"}
    r = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True,
                       timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    if check is not None:
        check(tmp_path, r.stdout)


_LINK = re.compile(r"\]\(([^)\s]+)\)")
_PATH = re.compile(r"`([A-Za-z0-9_./-]+\.(?:py|md|c|h|toml|txt))`")
_SCRIPT = re.compile(r"python3? ((?:[A-Za-z0-9_-]+/)+[A-Za-z0-9_]+\.py)")
_INCLUDE = re.compile(r"```\{literalinclude\} (\S+)")


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_file_a_page_refers_to_exists(page):
    text = page.read_text()
    refs = [(m, page.parent) for m in _LINK.findall(text) + _INCLUDE.findall(text)
            if not re.match(r"[a-z]+:", m) and not m.startswith("#")]
    # Paths in backticks and `python path/to/script.py` commands are relative to the root.
    refs += [(m, ROOT) for m in _PATH.findall(text) + _SCRIPT.findall(text) if "/" in m]
    missing = [m for m, base in refs if not (base / m.split("#")[0]).exists()]
    assert not missing, f"{page.name} refers to missing files: {missing}"


def test_nothing_in_the_repository_points_outside_it():
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                           cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    bad = re.compile("|".join(re.escape(s) for s in (".." + "/shared", "/work" + "/shared")))
    hits = [f for f in files if (ROOT / f).is_file() and (ROOT / f).suffix in
            (".py", ".md", ".toml", ".txt", ".c", ".h", ".cfg", "")
            and bad.search((ROOT / f).read_text(errors="replace"))]
    assert hits == []


def _resolve(dotted: str):
    import importlib

    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for attr in parts[k:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(dotted)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_code_name_a_page_mentions_exists(page):
    names = re.findall(r"`((?:automaton|components|studies|fmus)\.[A-Za-z0-9_.]+)`",
                       page.read_text())
    missing = []
    for n in names:
        try:
            _resolve(n)
        except (ImportError, AttributeError):
            missing.append(n)
    assert not missing, f"{page.name} mentions names the code does not have: {missing}"


def _code_text() -> str:
    return "\n".join(p.read_text() for pkg in ("automaton", "components", "studies", "fmus")
                     for p in sorted((ROOT / pkg).rglob("*")) if p.suffix in (".py", ".c", ".h"))


def test_every_decision_the_code_cites_is_defined():
    cited = {int(n) for n in re.findall(r"\bD(\d{1,2})\b", _code_text())}
    text = (DOCS / "decisions.md").read_text()
    defined = {int(n) for n in re.findall(r"^\*\*D(\d+) ", text, flags=re.M)}
    assert cited and cited <= defined, sorted(cited - defined)
    assert set(range(1, 20)) <= defined


def test_every_equation_the_code_cites_is_in_the_model():
    code = _code_text()
    cited = set()
    for m in re.finditer(r"\beqs?\.\s*\(?(\d+)\)?(?:\s*-\s*\(?(\d+)\)?)?", code):
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) else lo
        cited.update(range(lo, hi + 1))
    model = (DOCS / "model.md").read_text()
    present = {int(n) for n in re.findall(r"\((\d+)\)", model)} | \
        {int(n) for n in re.findall(r"\\tag\{(\d+)\}", model)} | \
        {n for a, b in re.findall(r"\((\d+)\)-\((\d+)\)", model)
         for n in range(int(a), int(b) + 1)}
    assert cited and cited <= present, sorted(cited - present)
