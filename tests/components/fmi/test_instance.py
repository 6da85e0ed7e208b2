"""FMU archives are checked before anything is extracted or parsed (issue 28): entry
paths, total unpacked size, compression ratio, modelDescription size; and a declared
``min`` refuses a parameter below it (the quadrotor's ``h_internal``)."""

from __future__ import annotations

import re
import zipfile

import hycosim.components.fmi.instance as instance
import pytest
from hycosim.automaton import FMUError, ParameterError
from hycosim.components.fmi import FMUBlock

MD = ('<?xml version="1.0"?><fmiModelDescription fmiVersion="2.0" modelName="m" guid="{x}">'
      '<CoSimulation modelIdentifier="m"/><ModelVariables/><ModelStructure/>'
      '</fmiModelDescription>')


def _fmu(path, entries: dict[str, bytes], method=zipfile.ZIP_DEFLATED):
    with zipfile.ZipFile(path, "w", method) as z:
        for name, data in entries.items():
            z.writestr(zipfile.ZipInfo(name), data, compress_type=method)
    return path


@pytest.mark.parametrize("entry", ["/etc/x", "..\\x.dll", "binaries/../../x.so", "C:/x.dll"])
def test_entries_outside_the_archive_are_refused(tmp_path, entry):
    p = _fmu(tmp_path / "bad.fmu", {"modelDescription.xml": MD.encode(), entry: b"x"})
    with pytest.raises(FMUError, match=r"bad\.fmu': the entry " + re.escape(repr(entry))
                       + " is not a relative path inside the archive"):
        FMUBlock("b", p)


def test_a_zip_bomb_and_oversized_descriptions_are_refused_before_extraction(tmp_path,
                                                                              monkeypatch):
    bomb = _fmu(tmp_path / "bomb.fmu", {"modelDescription.xml": MD.encode(),
                                        "resources/zeros": bytes(8 * 2**20)})
    with pytest.raises(FMUError, match=r"the entry 'resources/zeros' unpacks 8388608 bytes "
                                       r"from \d+ \(more than 200 times: a zip bomb\?\)"):
        FMUBlock("b", bomb)
    monkeypatch.setattr(instance, "MAX_MODEL_DESCRIPTION_BYTES", 100)
    with pytest.raises(FMUError, match=r"'modelDescription\.xml' has \d+ bytes, more than "
                                       r"MAX_MODEL_DESCRIPTION_BYTES = 100; refused before"):
        FMUBlock("b", _fmu(tmp_path / "md.fmu", {"modelDescription.xml": MD.encode()}))
    monkeypatch.setattr(instance, "MAX_MODEL_DESCRIPTION_BYTES", 2**20)
    monkeypatch.setattr(instance, "MAX_UNPACKED_BYTES", 1000)
    with pytest.raises(FMUError, match=r"unpacks \d+ bytes, more than MAX_UNPACKED_BYTES"):
        FMUBlock("b", _fmu(tmp_path / "big.fmu", {"modelDescription.xml": MD.encode(),
                                                  "r": b"x" * 2000}, zipfile.ZIP_STORED))
    with pytest.raises(FMUError, match="is not a readable zip archive|is not an FMU"):
        (tmp_path / "t.fmu").write_bytes(b"PK\x03\x04 truncated")
        FMUBlock("b", tmp_path / "t.fmu")


def test_a_declared_min_refuses_a_parameter_below_it(fmu_model):
    path = fmu_model("quadrotor", 2)
    with pytest.raises(ParameterError, match=r"`parameters`: 'h_internal' is a Real variable "
                                             r"declared with min=1e-09; got 0\.0"):
        FMUBlock("q", path, parameters={"h_internal": 0.0})
    assert FMUBlock("q", path, parameters={"h_internal": 0.005}).parameters == {
        "h_internal": [0.005]}
