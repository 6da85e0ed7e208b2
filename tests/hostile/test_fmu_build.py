"""``hycosim fmu build`` checks what its compiler made: no library, an empty one, one that
does not load or lacks the FMI functions is one line naming the compiler; a failing
compiler's message names it, its exit code and its first error, with its stderr; a missing
compiler is named; a failed build leaves no folder it made (issue 35)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest
from hycosim.automaton.exceptions import HycosimError
from hycosim.studies.cli import main

CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = [pytest.mark.skipif(CC is None or not sys.platform.startswith("linux"),
                                 reason="needs a C compiler and POSIX shell scripts"),
              pytest.mark.filterwarnings("ignore::DeprecationWarning")]


def _cc(tmp_path: Path, name: str, body: str) -> str:
    """A compiler script: answers --version as the real one, else runs ``body`` (``$out``
    is the file after -o)."""
    path = tmp_path / name
    path.write_text(f'#!/bin/sh\n[ "$1" = --version ] && exec {CC} --version\n'
                    f'out=""; prev=""\nfor a in "$@"; do [ "$prev" = -o ] && out="$a"; '
                    f'prev="$a"; done\n{body}\n')
    path.chmod(0o755)
    return str(path)


def _build(cc: str, out: Path, model: str = "quadrotor", fmi: int = 2) -> Path:
    pytest.importorskip("fmpy")
    from hycosim.fmus.build import build_model

    return build_model(model, fmi, out, cc=cc)


@pytest.mark.parametrize("body, why", [
    ("exit 0", "reported success but wrote no library quadrotor.so"),
    (': > "$out"', "reported success but wrote an empty library quadrotor.so"),
])
def test_a_compiler_that_writes_nothing_is_named(tmp_path, body, why):
    cc = _cc(tmp_path, "lazy-cc", body)
    with pytest.raises(HycosimError, match=rf"^compiling the FMI 2 FMU 'quadrotor': the C "
                                           rf"compiler '{cc}' {why}; check that compiler "
                                           rf"\(CC\)\.$"):
        _build(cc, tmp_path / "out")
    assert not (tmp_path / "out").exists()  # made by the build, removed with it


@pytest.mark.parametrize("body, why", [
    ('head -c 4096 /dev/urandom > "$out"', "invalid ELF header"),
    ('echo "not a library" > "$out"', "file too short")])
def test_a_library_that_does_not_load_is_refused(tmp_path, body, why):
    cc = _cc(tmp_path, "garbage-cc", body)
    with pytest.raises(HycosimError, match=rf"^compiling the FMI 2 FMU 'quadrotor': the "
                                           rf"library the C compiler '{cc}' made does not "
                                           rf"load \(OSError: {why}\); check that compiler "
                                           rf"\(CC\)\.$"):
        _build(cc, tmp_path / "out")


@pytest.mark.parametrize("fmi, missing", [
    (1, "quadrotor_fmiGetVersion, quadrotor_fmiInstantiateSlave, quadrotor_fmiDoStep, "
        "quadrotor_fmiFreeSlaveInstance"),
    (2, "fmi2GetVersion, fmi2Instantiate, fmi2FreeInstance, fmi2GetReal, fmi2DoStep"),
    (3, "fmi3GetVersion, fmi3FreeInstance, fmi3GetFloat64, fmi3InstantiateCoSimulation, "
        "fmi3DoStep")])
def test_a_library_without_the_fmi_functions_is_refused(tmp_path, fmi, missing):
    (tmp_path / "empty.c").write_text("int hycosim_nothing(void) { return 0; }\n")
    cc = _cc(tmp_path, "empty-cc", f'exec {CC} -shared -fPIC {tmp_path / "empty.c"} -o "$out"')
    with pytest.raises(HycosimError, match=rf"^compiling the FMI {fmi} FMU 'quadrotor': the "
                                           rf"library the C compiler '{cc}' made does not "
                                           rf"export {missing}; check that compiler \(CC\)\.$"):
        _build(cc, tmp_path / "out", fmi=fmi)


def test_a_model_exchange_library_needs_its_derivatives(tmp_path):
    from hycosim.fmus.build import entry_points

    assert entry_points(3, "timer", cs=False)[-2:] == ["fmi3InstantiateModelExchange",
                                                       "fmi3GetContinuousStateDerivatives"]
    assert entry_points(2, "timer", cs=False)[-1] == "fmi2GetDerivatives"


def test_a_failing_compiler_is_named_with_its_exit_code_and_stderr(tmp_path):
    cc = _cc(tmp_path, "failing-cc", 'echo "model.c:3:1: warning: unused" >&2\n'
                                     'echo "model.c:9:5: error: expected ;" >&2\nexit 4')
    with pytest.raises(HycosimError) as got:
        _build(cc, tmp_path / "out")
    lines = str(got.value).splitlines()
    assert lines[0] == (f"compiling the FMI 2 FMU 'quadrotor': the C compiler '{cc}' failed "
                        f"(exit 4): model.c:9:5: error: expected ;")
    assert lines[1:3] == ["model.c:3:1: warning: unused", "model.c:9:5: error: expected ;"]
    assert lines[3].startswith(f"command: {cc} -O2 -shared")


def test_the_command_line_names_a_missing_compiler_and_leaves_no_folder(tmp_path, capsys,
                                                                        monkeypatch):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    out = tmp_path / "new" / "fmus"
    assert main(["fmu", "build", "--fmi", "2", "--out", str(out)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"hycosim fmu: error: no C compiler: {str(tmp_path / 'no-such-cc')!r} (from $CC) is not "
        f"on the PATH; install gcc or set CC to a C compiler."]
    assert not (tmp_path / "new").exists()
