"""Messages that misled or tracebacks, now one line naming the file, key or value (issue 35):
a TOML file with a byte-order mark, a 100 000-character name, ``--dask ''``, a Dask port
nothing listens on, a full disk's write that names no file, an SSD of 3000 nested
systems."""

from __future__ import annotations

import errno
import socket
from pathlib import Path

import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies.cli import main


def _err(capsys) -> list[str]:
    return capsys.readouterr().err.splitlines()


def test_a_toml_file_with_a_bom_says_bom(tmp_path, capsys):
    sc = tmp_path / "bom.toml"
    sc.write_bytes(b"\xef\xbb\xbfduration = 0.1\n")
    assert main(["run", str(sc), "--out", str(tmp_path / "o")]) == 2
    assert _err(capsys) == [f"hycosim run: error: `scenario` file {str(sc)!r} starts with a "
                            f"byte-order mark (BOM), which TOML does not allow; save it as "
                            f"UTF-8 without BOM."]


def test_a_100000_character_out_is_one_short_line_and_exit_2(tmp_path, capsys):
    out = tmp_path / ("x" * 100_000)
    assert main(["run", "paper-nominal", "--duration", "0.1", "--out", str(out)]) == 2
    (line,) = _err(capsys)
    assert line.startswith("hycosim run: error: `--out` '") and line.endswith(
        f" ({len(str(out))} characters) cannot be used: File name too long.") and len(line) < 300


def test_a_100000_character_scenario_name_makes_a_folder_of_a_cut_name(tmp_path, monkeypatch,
                                                                       capsys):
    sc = tmp_path / "long.toml"
    sc.write_text(f'name = "{"n" * 100_000}"\nduration = 0.1\n')
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(sc), "--no-figures"]) == 0
    (folder,) = [p for p in (tmp_path / "runs").iterdir() if not p.is_symlink()]
    assert folder.name.startswith("n" * 100 + "-") and len(folder.name) == 100 + 16


@pytest.mark.parametrize("command", [["sweep", "SPEC"], ["study", "paper", "--quick"]])
def test_an_empty_dask_address_is_refused_not_local(tmp_path, capsys, command):
    spec = tmp_path / "s.toml"
    spec.write_text('base = "paper-noise"\nseeds = [1]\n[set]\nduration = 0.1\n')
    args = [str(spec) if a == "SPEC" else a for a in command]
    assert main([*args, "--dask", "", "--out", str(tmp_path / "o")]) == 2
    assert _err(capsys) == [f"hycosim {command[0]}: error: `--dask` must be 'local' or a "
                            f"scheduler address tcp://HOST:PORT (or tls://HOST:PORT); got ''."]
    assert not (tmp_path / "o").exists()


def test_a_dask_port_nothing_listens_on_is_said_at_once_and_leaves_no_folder(tmp_path,
                                                                            capsys):
    pytest.importorskip("distributed")
    with socket.socket() as s:  # a port that was free a moment ago: nothing listens
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    spec = tmp_path / "s.toml"
    spec.write_text('base = "paper-noise"\nseeds = [1]\n[set]\nduration = 0.1\n')
    assert main(["sweep", str(spec), "--dask", f"tcp://127.0.0.1:{port}", "--out",
                 str(tmp_path / "o")]) == 2
    assert _err(capsys)[-1] == (
        f"hycosim sweep: error: `--dask` 'tcp://127.0.0.1:{port}': nothing listens there "
        f"(connection refused); start the scheduler (dask scheduler --port {port}) or check "
        f"the address.")
    assert not (tmp_path / "o").exists()


def test_a_full_disk_write_that_names_no_file_names_the_output_folder(tmp_path, capsys,
                                                                     monkeypatch):
    import hycosim.studies.output as output

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(output, "save_run", full)
    monkeypatch.setattr("hycosim.studies.run.save_run", full, raising=False)
    out = tmp_path / "o"
    assert main(["run", "paper-nominal", "--duration", "0.1", "--no-figures", "--out",
                 str(out)]) == 1
    assert _err(capsys)[-1] == (f"hycosim run: error: [Errno 28] No space left on device "
                                f"(writing into {str(out)!r})")


def test_an_ssd_of_3000_nested_systems_is_refused_in_one_line(tmp_path):
    from hycosim.components.fmi.ssp import MAX_SYSTEM_DEPTH, read_ssp

    n = 3000
    ssd = tmp_path / "deep.ssd"
    ssd.write_text('<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription '
                   'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
                   'version="1.0" name="s">'
                   + "".join(f'<ssd:System name="s{i}"><ssd:Elements>' for i in range(n))
                   + "</ssd:Elements></ssd:System>" * n + "</ssd:SystemStructureDescription>")
    with pytest.raises(ParameterError, match=rf"<ssd:System name='s{MAX_SYSTEM_DEPTH + 1}'>: "
                                             rf"systems nested more than MAX_SYSTEM_DEPTH = "
                                             rf"{MAX_SYSTEM_DEPTH} levels deep are not "
                                             rf"supported\.$"):
        read_ssp(ssd)
    assert Path(ssd).is_file()
