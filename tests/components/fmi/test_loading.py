"""Loading FMUs leaves nothing behind (issue 33): a shared library that fails to load
is one error line naming it, and the process's working folder and temporary folders are
as they were, so the next FMU loads."""

from __future__ import annotations

import os
import tempfile
import zipfile
from pathlib import Path

import pytest
from hycosim.automaton import Diagram, FMUError, simulate
from hycosim.components.fmi import FMUBlock


@pytest.fixture(scope="module")
def crane(fmu_model):
    return fmu_model("crane", 2)


def _rewrite(src: Path, dst: Path, library: bytes | None) -> Path:
    """A copy of the FMU ``src`` whose shared library is ``library`` (None: left out)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for info in zin.infolist():
            if info.filename.endswith(".so"):
                if library is not None:
                    zout.writestr(info.filename, library)
            else:
                zout.writestr(info, zin.read(info.filename))
    return dst


def _temporary_folders() -> set[str]:
    return set(os.listdir(tempfile.gettempdir()))


def _run(path) -> float:
    tr = simulate(Diagram([FMUBlock("crane", path)]), 1e-3, 0.01)
    return float(tr["crane.body.x"][-1, 0])


@pytest.mark.parametrize("library, why", [
    (b"not an ELF file", r"the shared library binaries/linux64/crane\.so cannot be loaded: "
                         r".*(invalid ELF header|too short|file too short)"),
    (None, r"the shared library binaries/linux64/crane\.so is not in the archive \(no binary "
           r"for this platform\); it holds no binaries")])
def test_a_failed_load_is_one_line_and_the_next_fmu_loads(crane, tmp_path, library, why):
    bad = _rewrite(crane, tmp_path / "broken.fmu", library)
    cwd, before = os.getcwd(), _temporary_folders()
    block = FMUBlock("crane", bad)  # the modelDescription is fine: built
    with pytest.raises(FMUError, match=rf"^FMU block 'crane' \(broken\.fmu\): {why}") as err:
        block.initialize(0.0)
    assert "\n" not in str(err.value) and str(err.value).endswith(".")
    assert os.getcwd() == cwd  # the working folder is where it was
    assert _temporary_folders() <= before  # the unzipped copy is gone
    with pytest.raises(FMUError, match=r"is not initialised \(the shared library cannot be "
                                       r"loaded\); call initialize\(\)"):
        block.get_value("body.x")
    # the same process loads a good FMU afterwards, and runs it
    assert _run(crane) != 0.5  # it moved from its start
    assert os.getcwd() == cwd

