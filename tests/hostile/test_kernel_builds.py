"""The kernel cache verifies what it loads, with real processes and a cache of its own:
a truncated or altered library is rebuilt (one line), a miscompiled one (a compiler that
changes one constant) is caught by its self-test and not used, another ``CC`` rebuilds,
a hanging compiler is stopped at its limit (one line, numpy), and ``status()`` says it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers import ROOT

_CC = shutil.which("gcc") or shutil.which("cc")
pytestmark = pytest.mark.skipif(_CC is None or os.name != "posix",
                                reason="needs a C compiler and POSIX shell scripts")

#: Loads the fleet plant's kernel library and prints automaton.native.status() as JSON.
LOAD_FLEET = ("import json; from hycosim.automaton.native import status; "
              "from hycosim.components.quadrotor.plant import LIBRARY; LIBRARY.load(); "
              "print(json.dumps(status()))")
#: Loads every kernel library and prints automaton.native.status() as JSON.
LOAD = ("import json; from hycosim.automaton.native import status; "
        "from hycosim.components import registered; "
        "[a.library.load() for a in registered().values()]; print(json.dumps(status()))")
#: The kernel libraries of the project (one per block module that has kernels, and the
#: native step's runner, automaton/chain.c, which the blocks' self-tests run).
LIBRARIES = 9


def _python(code: str, cache: Path, **env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT), "XDG_CACHE_HOME": str(cache),
                               "CC": _CC, **env})


def _notices(err: str) -> list[str]:
    return [x for x in err.splitlines() if x.startswith("hycosim: ")]


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """A kernel cache with every library built by the usual compiler."""
    cache = tmp_path_factory.mktemp("cache")
    res = _python(LOAD, cache)
    assert res.returncode == 0 and json.loads(res.stdout)["in_use"], res.stderr
    assert len(list((cache / "hycosim").glob("*.so"))) == LIBRARIES
    return cache


def _copy(built: Path, tmp_path: Path) -> Path:
    cache = tmp_path / "cache"
    shutil.copytree(built, cache)
    return cache


def test_truncated_or_altered_libraries_are_rebuilt_with_one_line_each(built, tmp_path):
    cache = _copy(built, tmp_path)
    libs = sorted((cache / "hycosim").glob("*.so"))
    for so in libs[:-1]:  # cut in half, as a full disk or an interrupted copy leaves it
        so.write_bytes(so.read_bytes()[: so.stat().st_size // 2])
    data = bytearray(libs[-1].read_bytes())
    data[len(data) // 2] ^= 0x01  # one flipped bit
    libs[-1].write_bytes(bytes(data))
    res = subprocess.run([sys.executable, "-m", "hycosim.studies.cli", "run", "paper-noise",
                          "--duration", "0.1", "--no-figures", "--out", str(tmp_path / "r")],
                         cwd=ROOT, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "PYTHONPATH": str(ROOT),
                              "XDG_CACHE_HOME": str(cache), "CC": _CC})
    assert res.returncode == 0, res.stderr  # a completed run, never a signal
    lines = _notices(res.stderr)
    assert sorted(lines) == sorted(
        f"hycosim: the cached kernel library {so} is damaged (its SHA-256 is not the one "
        f"recorded); rebuilding it." for so in libs)
    res = _python(LOAD, cache)  # rebuilt whole: the next start loads them silently
    assert not _notices(res.stderr) and json.loads(res.stdout)["in_use"]
    assert all(v == {"state": "compiled", "reason": None}
               for v in json.loads(res.stdout)["libraries"].values())


def test_a_miscompiled_kernel_is_caught_and_another_cc_rebuilds(built, tmp_path):
    cache = _copy(built, tmp_path)
    wrapper = tmp_path / "bad-cc"
    # a compiler that changes one constant: the RK4 weight 1/6 of the fleet plant's step
    wrapper.write_text(f"""#!{sys.executable}
import os, sys, tempfile
args = []
for a in sys.argv[1:]:
    if a.endswith(".c"):
        text = open(a).read().replace("(hs / 6.0)", "(hs / 6.01)")
        d = tempfile.mkdtemp()
        a = os.path.join(d, os.path.basename(a))
        open(a, "w").write(text)
    args.append(a)
os.execv({_CC!r}, [{_CC!r}, *args])
""")
    wrapper.chmod(0o755)
    res = _python(LOAD_FLEET, cache, CC=str(wrapper))
    st = json.loads(res.stdout)
    assert st["libraries"]["quadfleet"]["state"] == "numpy"
    why = st["libraries"]["quadfleet"]["reason"]
    assert why.startswith("failed its self-test: QuadrotorFleet ") and \
        "compiled and numpy differ (largest difference" in why
    (line,) = _notices(res.stderr)
    assert line.startswith("hycosim: the freshly built kernel 'quadfleet' differs from its "
                           "numpy reference (QuadrotorFleet ") and "it is not used" in line
    # another compiler, another cache entry: built anew (and refused), gcc's left as it was
    assert len(list((cache / "hycosim").glob("*.so"))) == LIBRARIES
    assert len(list((cache / "hycosim").glob("quadfleet-*.bad"))) == 1
    # remembered as bad for that compiler: not built again, said again
    res = _python(LOAD_FLEET, cache, CC=str(wrapper))
    (line,) = _notices(res.stderr)
    assert "failed its self-test with this compiler" in line


def test_a_hanging_compiler_is_stopped_at_its_limit_with_one_line(tmp_path):
    hang = tmp_path / "hang-cc"
    # answers --version, then hangs in a child of its own (as cc1 would)
    hang.write_text(f"#!/bin/sh\n[ \"$1\" = --version ] && exec {_CC} --version\n"
                    f"sleep 600 &\nwait\n")
    hang.chmod(0o755)
    t0 = time.monotonic()
    res = _python(LOAD, tmp_path / "cache", CC=str(hang), HYCOSIM_CC_TIMEOUT="2")
    wall = time.monotonic() - t0
    assert res.returncode == 0, res.stderr
    (line,) = _notices(res.stderr)  # the other kernels do not wait again
    assert line.startswith("hycosim: the C compiler did not finish within 2 s building the "
                           "kernel ") and line.endswith("; numpy is used.")
    st = json.loads(res.stdout)
    assert not st["in_use"] and wall < 2 + 30
    assert {v["reason"] for v in st["libraries"].values()} == {
        "the C compiler did not finish within 2 s"}
    assert not list((tmp_path / "cache" / "hycosim").glob("*.so"))  # nothing half-built kept


def test_the_fmu_build_uses_the_same_finder_and_time_limit(tmp_path, monkeypatch):
    # one compiler finder (automaton.native.compiler): the FMU build is stopped at the
    # kernels' limit (HYCOSIM_CC_TIMEOUT) as they are, and names it
    pytest.importorskip("fmpy")
    from hycosim.automaton.exceptions import HycosimError
    from hycosim.fmus import build

    hang = tmp_path / "hang-cc"
    hang.write_text(f"#!/bin/sh\n[ \"$1\" = --version ] && exec {_CC} --version\n"
                    f"sleep 600 &\nwait\n")
    hang.chmod(0o755)
    monkeypatch.setenv("HYCOSIM_CC_TIMEOUT", "1")
    t0 = time.monotonic()
    with pytest.raises(HycosimError, match=r"compiling the FMI 2 FMU 'quadrotor': the C compiler "
                                           r"did not finish within 1 s \(HYCOSIM_CC_TIMEOUT\)"):
        build.build_fmu(2, tmp_path / "out", cc=str(hang))
    assert time.monotonic() - t0 < 1 + 30
    assert not list((tmp_path / "out").glob("*.fmu"))
