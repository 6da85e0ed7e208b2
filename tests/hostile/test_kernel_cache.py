"""A kernel cache whose stamps vouch for what is not the library: another valid library put
in its place with its stamp (it lacks the entry points: ``undefined symbol``), a stamp that
is not UTF-8 (``UnicodeDecodeError`` on every run), garbage with a matching stamp (silently
numpy); each is one line and a rebuild, never a traceback (issue 35)."""

from __future__ import annotations

import hashlib
import json

from tests.hostile.test_kernel_builds import LOAD, _copy, _notices, _python, built  # noqa: F401


def _libs(cache):
    return sorted((cache / "hycosim").glob("*.so"))


def _rebuilt(cache, tmp_path, expected: list[str]) -> None:
    res = _python(LOAD, cache)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr, res.stderr
    assert sorted(_notices(res.stderr)) == sorted(expected), res.stderr
    st = json.loads(res.stdout)
    assert all(v == {"state": "compiled", "reason": None} for v in st["libraries"].values())
    again = _python(LOAD, cache)  # rebuilt whole: the next start loads them silently
    assert not _notices(again.stderr) and json.loads(again.stdout)["in_use"]


def test_another_library_in_a_librarys_place_is_rebuilt(built, tmp_path):  # noqa: F811
    cache = _copy(built, tmp_path)
    # two libraries LOAD loads (the native step's runner is loaded by a run, not by LOAD)
    a, b = [p for p in _libs(cache) if not p.name.startswith("chain-")][:2]
    b.write_bytes(a.read_bytes())  # a's library and stamp under b's name
    b.with_suffix(".sha256").write_bytes(a.with_suffix(".sha256").read_bytes())
    res = _python(LOAD, cache)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    (line,) = _notices(res.stderr)
    assert line.startswith(f"hycosim: the cached kernel library {b} cannot be used (it lacks "
                           f"k_") and line.endswith(": another library in its place); "
                                                    "rebuilding it."), line
    _rebuilt(cache, tmp_path, [])


def test_a_stamp_that_is_not_utf8_is_a_damaged_stamp(built, tmp_path):  # noqa: F811
    cache = _copy(built, tmp_path)
    so = _libs(cache)[0]
    so.with_suffix(".sha256").write_bytes(b"\xff\xfe\x00garbage")
    _rebuilt(cache, tmp_path, [f"hycosim: the cached kernel library {so} is damaged (its "
                               f"SHA-256 is not the one recorded); rebuilding it."])


def test_garbage_with_a_matching_stamp_is_rebuilt(built, tmp_path):  # noqa: F811
    cache = _copy(built, tmp_path)
    so = _libs(cache)[0]
    so.write_bytes(b"not a library" * 100)
    so.with_suffix(".sha256").write_text(hashlib.sha256(so.read_bytes()).hexdigest())
    res = _python(LOAD, cache)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    (line,) = _notices(res.stderr)
    assert line.startswith(f"hycosim: the cached kernel library {so} cannot be used (it does "
                           f"not load: ") and line.endswith("; rebuilding it."), line
    assert json.loads(res.stdout)["libraries"][so.name.split("-")[0]]["state"] == "compiled"
