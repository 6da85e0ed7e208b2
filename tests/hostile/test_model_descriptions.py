"""An FMU whose modelDescription lacks what every FMU carries: its GUID (FMI 2.0) or
instantiation token (FMI 3.0), a variable's valueReference or name; one line naming the FMU
and what is missing (before: Python's words, ``'NoneType' object has no attribute
'encode'``) (issue 35)."""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import pytest
from hycosim.automaton.exceptions import FMUError
from hycosim.components.fmi.instance import read_description


def _variant(src: Path, out: Path, edit) -> Path:
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(out, "w") as w:
        for info in z.infolist():
            data = z.read(info)
            w.writestr(info, edit(data) if info.filename == "modelDescription.xml" else data)
    return out


@pytest.mark.parametrize("fmi, token", [(2, "guid"), (3, "instantiationToken")])
def test_a_model_description_without_its_token_is_one_line(quadrotor_fmus, tmp_path, fmi,
                                                           token):
    bad = _variant(quadrotor_fmus[fmi], tmp_path / "notoken.fmu",
                   lambda d: re.sub(rf' {token}="[^"]*"'.encode(), b"", d))
    with pytest.raises(FMUError, match=rf"^'{re.escape(str(bad))}': its modelDescription "
                                       rf"\(FMI {fmi}\.0\) has no `{token}`, which every FMU "
                                       rf"carries to check its instances; rebuild or re-export "
                                       rf"the FMU\.$"):
        read_description(bad)


@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize("attribute", ["valueReference", "name"])
def test_a_variable_without_its_value_reference_or_name_is_one_line(quadrotor_fmus, tmp_path,
                                                                    fmi, attribute):
    def drop(d: bytes) -> bytes:  # the attribute of the first variable
        head, sep, tail = d.partition(b"<ModelVariables")
        return head + sep + re.sub(rf' {attribute}="[^"]*"'.encode(), b"", tail, count=1)

    bad = _variant(quadrotor_fmus[fmi], tmp_path / "novr.fmu", drop)
    who = "number 1" if attribute == "name" else "'time'"
    with pytest.raises(FMUError, match=rf"its modelDescription's variable {who} has no "
                                       rf"`{attribute}`; every variable needs a name and a "
                                       rf"valueReference\.$"):
        read_description(bad)
    assert read_description(quadrotor_fmus[fmi]).fmiVersion == f"{fmi}.0"  # the original


def test_a_model_description_not_in_its_encoding_names_the_fmu_and_the_byte(quadrotor_fmus,
                                                                            tmp_path):
    """A Latin-1 byte in a UTF-8 description (before: fmpy named a modelDescription.xml in
    the FMU's folder that does not exist)."""
    bad = _variant(quadrotor_fmus[2], tmp_path / "latin1.fmu",
                   lambda d: d.replace(b'description="', b'description="\xe9', 1))
    with pytest.raises(FMUError, match=rf"^'{re.escape(str(bad))}': its modelDescription.xml "
                                       rf"is not UTF-8 text \(the encoding its XML declaration "
                                       rf"gives\): byte \d+ is 0xe9\.$"):
        read_description(bad)
    # declared as Latin-1, the same byte is text
    fine = _variant(quadrotor_fmus[2], tmp_path / "declared.fmu",
                    lambda d: d.replace(b'encoding="UTF-8"', b'encoding="ISO-8859-1"')
                    .replace(b'description="', b'description="\xe9', 1))
    assert read_description(fine).fmiVersion == "2.0"


def test_a_model_description_that_is_not_well_formed_is_one_line(quadrotor_fmus, tmp_path):
    bad = _variant(quadrotor_fmus[3], tmp_path / "cut.fmu", lambda d: d[: len(d) // 2])
    with pytest.raises(FMUError, match=r"its modelDescription.xml is not well-formed XML: "):
        read_description(bad)
