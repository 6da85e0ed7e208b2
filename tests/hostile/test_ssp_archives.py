"""SSP archives are refused before anything is unpacked when they break an FMU's limits:
a member that unpacks a thousand times its size, too much in all, too many members, a
name that leaves the archive, one name twice (a second SystemStructure.ssd silently
replaced the first), an archive that is not readable (issue 35)."""

from __future__ import annotations

import re
import warnings
import zipfile
from pathlib import Path

import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.components.fmi import instance
from hycosim.components.fmi.ssp import read_ssp
from hycosim.studies.cli import main

SSD = ('<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription '
       'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0" '
       'name="s"><ssd:System name="s"/></ssd:SystemStructureDescription>\n')


def _ssp(tmp_path: Path, *members: tuple[str, bytes], name: str = "a.ssp") -> Path:
    path = tmp_path / name
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # zipfile: "Duplicate name"
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
            for member, data in members:
                z.writestr(member, data)
    return path


def _refused(path: Path, message: str) -> None:
    """Refused with ``message`` (a regex), and nothing unpacked into the temporary folder."""
    import tempfile

    before = set(Path(tempfile.gettempdir()).glob("hycosim-ssp-*"))
    with pytest.raises(ParameterError, match=message):
        read_ssp(path)
    assert set(Path(tempfile.gettempdir()).glob("hycosim-ssp-*")) == before


def test_a_member_that_unpacks_a_thousand_times_its_size_is_refused(tmp_path):
    p = _ssp(tmp_path, ("SystemStructure.ssd", SSD.encode()), ("bomb.bin", bytes(8 * 2**20)))
    _refused(p, rf"^`path`: the SSP {re.escape(repr(str(p)))}: the entry 'bomb.bin' unpacks "
                rf"8388608 bytes from \d+ \(more than 200 times: a zip bomb\?\); refused "
                rf"before extraction\.$")


def test_an_archive_that_unpacks_too_much_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(instance, "MAX_UNPACKED_BYTES", 1000)
    p = _ssp(tmp_path, ("SystemStructure.ssd", SSD.encode()), ("data.bin", b"x" * 900))
    _refused(p, rf"^`path`: the SSP {re.escape(repr(str(p)))} unpacks \d+ bytes, more than "
                rf"MAX_UNPACKED_BYTES = 1000; refused before extraction\.$")


def test_an_archive_of_too_many_members_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(instance, "MAX_ENTRIES", 3)
    p = _ssp(tmp_path, ("SystemStructure.ssd", SSD.encode()),
             *((f"resources/{k}.txt", b"") for k in range(3)))
    _refused(p, rf"^`path`: the SSP {re.escape(repr(str(p)))} holds 4 entries, more than "
                rf"MAX_ENTRIES = 3; refused before extraction\.$")


@pytest.mark.parametrize("member", ["../escape.fmu", "/etc/escape.fmu", "a/../../escape.fmu",
                                    "\\\\escape.fmu", "C:/escape.fmu"])
def test_a_member_outside_the_archive_is_refused(tmp_path, member):
    p = _ssp(tmp_path, ("SystemStructure.ssd", SSD.encode()), (member, b"x"))
    _refused(p, rf"holds a file outside its root: {re.escape(repr(member))}\.$")
    assert not (tmp_path.parent / "escape.fmu").exists()


def test_a_backslash_in_a_member_name_is_refused(tmp_path):
    p = _ssp(tmp_path, ("SystemStructure.ssd", SSD.encode()), ("resources\\x.txt", b"x"))
    _refused(p, r"the entry 'resources\\\\x.txt' is not a relative path inside the archive "
                r"\(absolute, a drive, a backslash or '\.\.'\)\.$")


@pytest.mark.parametrize("second", ["SystemStructure.ssd", "systemstructure.SSD"])
def test_a_second_system_structure_is_refused_not_silently_used(tmp_path, second):
    other = SSD.replace('name="s"', 'name="other"')
    p = _ssp(tmp_path, ("SystemStructure.ssd", SSD.encode()), (second, other.encode()))
    same = "" if second == "SystemStructure.ssd" else " \\(as 'SystemStructure.ssd'\\)"
    _refused(p, rf"^`path`: the SSP {re.escape(repr(str(p)))} holds the entry "
                rf"{re.escape(repr(second))} twice{same}: one copy would silently replace the "
                rf"other; refused before extraction\.$")


def test_an_unreadable_archive_is_one_line(tmp_path):
    p = _ssp(tmp_path, ("SystemStructure.ssd", SSD.encode()))
    data = bytearray(p.read_bytes())
    at = data.rfind(b"PK\x01\x02")  # the central directory's entry: cut its signature
    data[at:at + 4] = b"XXXX"
    p.write_bytes(bytes(data))
    _refused(p, rf"^`path`: the SSP {re.escape(repr(str(p)))} is not a readable zip archive: ")


def test_run_ssp_refuses_a_zip_bomb_in_one_line_with_exit_2(tmp_path, capsys):
    p = _ssp(tmp_path, ("SystemStructure.ssd", SSD.encode()), ("bomb.bin", bytes(8 * 2**20)))
    assert main(["run-ssp", str(p), "--out", str(tmp_path / "o"), "--no-figures"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(
        f"hycosim run-ssp: error: `path`: the SSP {str(p)!r}: the entry 'bomb.bin' unpacks "), err
    assert not (tmp_path / "o").exists()


def test_an_external_entity_in_a_system_description_is_refused(tmp_path):
    ssd = tmp_path / "xxe.ssd"
    ssd.write_text('<?xml version="1.0" encoding="UTF-8"?>\n<!DOCTYPE s [<!ENTITY x SYSTEM '
                   '"file:///etc/passwd">]>\n' + SSD.split("\n", 1)[1].replace('name="s"',
                                                                               'name="&x;"', 1))
    with pytest.raises(ParameterError, match=r"^the system structure description 'xxe.ssd' is "
                                             r"not well-formed XML: reference to external "
                                             r"entity"):
        read_ssp(ssd)


def test_an_entity_bomb_in_a_system_description_is_refused(tmp_path):
    ents = '<!ENTITY a "aaaaaaaaaa">' + "".join(
        f'<!ENTITY {chr(98 + i)} "{("&" + chr(97 + i) + ";") * 10}">' for i in range(9))
    ssd = tmp_path / "lol.ssd"
    ssd.write_text(f'<?xml version="1.0"?>\n<!DOCTYPE s [{ents}]>\n'
                   + SSD.split("\n", 1)[1].replace('name="s"', 'name="&j;"', 1))
    with pytest.raises(ParameterError, match=r"is not well-formed XML: limit on input "
                                             r"amplification factor"):
        read_ssp(ssd)
