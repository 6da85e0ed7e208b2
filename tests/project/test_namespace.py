"""The install namespace (D29): the wheel puts ``hycosim`` alone at the top of site-packages,
ships ``py.typed``, imports beside PyPI's ``automaton`` (a state-machine library whose name
the rooms once took), and a user's mypy finds hycosim's types."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from tests.helpers import ROOT


def _pip(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pip", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    r = _pip("wheel", "--no-deps", "-q", "-w", str(out), str(ROOT))
    assert r.returncode == 0, r.stderr
    (whl,) = out.glob("hycosim-*.whl")
    return whl


def test_the_wheel_installs_hycosim_alone_with_py_typed(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/", 1)[0] for n in names}
    dist_info = {t for t in top if t.endswith(".dist-info")}
    assert len(dist_info) == 1 and dist_info.pop().startswith("hycosim-")
    assert top - {t for t in top if t.endswith(".dist-info")} == {"hycosim"}, sorted(top)
    assert "hycosim/py.typed" in names
    for room in ("automaton", "components", "fmus", "studies"):
        assert f"hycosim/{room}/__init__.py" in names, room
    # the study's data: the stored searches (without them it would run its hand grids)
    assert "hycosim/studies/paper/tunings.toml" in names


@pytest.fixture(scope="module")
def site(wheel, tmp_path_factory) -> Path:
    """The wheel installed into a scratch folder beside PyPI's ``automaton`` (with its own
    dependencies; ours come from the running environment)."""
    target = tmp_path_factory.mktemp("site")
    r = _pip("install", "-q", "--no-deps", "--target", str(target), str(wheel))
    assert r.returncode == 0, r.stderr
    r = _pip("install", "-q", "--target", str(target), "automaton", timeout=300)
    if r.returncode != 0:
        pytest.skip("PyPI's `automaton` could not be installed (no network or index?): "
                    + (r.stderr.strip().splitlines() or ["no output"])[-1])
    return target


def _python(site: Path, code: str, cwd: Path) -> subprocess.CompletedProcess:
    # The scratch folder first, the venv's own packages (numpy, control, ...) after it; the
    # repository is not on the path (cwd elsewhere), so the installed copy is what imports.
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True,
                          text=True, timeout=120, env=env)


def test_hycosim_imports_beside_pypis_automaton(site, tmp_path):
    code = (
        "import automaton, hycosim\n"
        "from automaton import machines\n"  # PyPI's automaton: a state-machine library
        "from hycosim import Diagram, Master, StateSpace\n"
        "import hycosim.automaton as engine\n"
        "m = machines.FiniteMachine()\n"
        "m.add_state('up'); m.add_state('down'); m.add_transition('up', 'down', 'fall')\n"
        "m.default_start_state = 'up'; m.initialize(); m.process_event('fall')\n"
        "assert m.current_state == 'down'\n"
        "assert engine.Diagram is Diagram and Diagram.__module__ == 'hycosim.automaton.diagram'\n"
        "print(automaton.__file__); print(hycosim.__file__)\n")
    r = _python(site, code, tmp_path)
    assert r.returncode == 0, r.stderr
    pypi_file, ours = r.stdout.split()
    assert Path(pypi_file).parent == site / "automaton"
    assert Path(ours).parent == site / "hycosim"


def test_a_users_mypy_finds_hycosims_types(site, tmp_path):
    pytest.importorskip("mypy")
    script = tmp_path / "user.py"
    script.write_text(
        "from hycosim import Diagram\n"
        "from hycosim.automaton import Gain\n"
        "d = Diagram()\n"
        "reveal_type(d.add)\n"
        "d.connect(1, 'g.in')\n")  # a deliberate type error: src must be a str
    # mypy reads an installed package's types where py.typed says it has them: the scratch
    # site-packages is on the interpreter's path (PYTHONPATH), no config of ours is read.
    r = subprocess.run([sys.executable, "-m", "mypy", "--no-incremental", "--python-executable",
                        sys.executable, "--config-file", os.devnull, str(script)],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(site)})
    out = r.stdout
    assert "import-not-found" not in out and "import-untyped" not in out, out
    assert 'Revealed type is "def (block: hycosim.automaton.block.Block) -> ' \
           'hycosim.automaton.block.Block"' in out, out
    assert 'Argument 1 to "connect" of "Diagram" has incompatible type "int"' in out, out
    assert r.returncode == 1, out
