"""The docs stand alone: the Sphinx build passes with warnings as errors, every
tutorial script runs, and every file the README and the docs refer to is in
the repository (nothing points outside it)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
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
    for name in ("automaton.trace.Trace.save_mat", "automaton.blocks.UnitDelay",
                 "components.quadrotor.fmu_fleet.check_hover_trim"):
        assert f'id="{name}"' in api, name
    model = (tmp_path / "model.html").read_text()
    assert all(f"\\tag{{{n}}}" in model for n in (6, 9, 12, 17, 18, 20, 21, 47, 55))


def test_every_module_is_in_the_api_reference():
    api = (DOCS / "api.md").read_text()
    listed = set(re.findall(r"\.\. automodule:: (\S+)", api))
    skip = {"studies.fmu_cli", "fmus.pythonfmu.quadrotor_py"}  # a CLI stub; needs pythonfmu
    for pkg in ("automaton", "components", "studies", "fmus"):
        for p in (ROOT / pkg).rglob("*.py"):
            rel = p.relative_to(ROOT).with_suffix("")
            if rel.name == "__init__" or rel.parts[1] in ("benchmarks", "examples"):
                continue
            mod = ".".join(rel.parts)
            assert mod in listed or mod in skip, f"{mod} is not in docs/api.md"


def test_the_swap_fmu_tutorial_runs(tmp_path):
    pytest.importorskip("pythonfmu")
    r = _run(DOCS / "tutorials" / "swap_fmu.py", "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith("caught: scenario key `plant.m`: fed the hover thrust")
    diff = float(re.search(r"largest state difference to the Python plant (\S+)",
                           r.stdout).group(1))
    assert diff < 1e-12  # the exported plant is our model: same numbers
    assert (tmp_path / "swap-trace.mat").is_file() and (tmp_path / "swap-trace.csv").is_file()


def test_the_stability_tutorial_runs_and_its_numbers_check(tmp_path):
    pytest.importorskip("cvxpy")
    r = _run(DOCS / "tutorials" / "stability_report.py", "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    assert "STABLE" in r.stdout and "a common quadratic Lyapunov function exists" in r.stdout
    # Independent check: the eigenvalues of A_HS solve lambda^2 + k2 g lambda + k1 g = 0 for
    # each eigenvalue g of G = D - A + L (eq. 57), here k1 = 1, k2 = 2 and L = e0 e0'.
    A = np.loadtxt(tmp_path / "arrow.csv", delimiter=",")
    G = np.diag(A.sum(axis=1)) - A
    G[0, 0] += 1.0
    lam = [np.roots([1.0, 2.0 * g, g]) for g in np.linalg.eigvalsh(G)]
    expect = max(float(np.max(v.real)) for v in lam)
    got = float(re.search(r"max Re eig\(A_HS\) = (\S+)", r.stdout).group(1))
    assert abs(got - expect) < 1e-4
    assert (tmp_path / "report" / "report.md").is_file()


def test_every_tutorial_has_a_test():
    here = Path(__file__).read_text()
    assert TUTORIALS and all(f'"{p.name}"' in here for p in TUTORIALS)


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
