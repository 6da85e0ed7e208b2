"""Atomic file writes: write under a temporary name beside the target, then rename.

A reader never sees a half-written file under its final name, and a writer
interrupted (Ctrl-C, SIGTERM, a full disk, a crash) leaves the previous file
as it was. The temporary name is in the target's own folder (a rename across
file systems is not atomic), starts with a dot, carries the writer's pid and a
random part (two writers never share one) and keeps the target's suffix (so
writers that pick a format by the file name, such as Pillow's, still do).

>>> with atomic_path(out / "animation.gif") as tmp:   # doctest: +SKIP
...     writer.save(tmp)
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "write_bytes", "write_text"]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, fsync: bool = True) -> Iterator[Path]:
    """A temporary path beside ``path``, renamed onto ``path`` when the block ends normally.

    Parameters
    ----------
    path : path
        The file to write; its folder must exist.
    fsync : bool
        Flush the written file to disk before the rename, so that a power loss
        leaves the old file or the whole new one (not an empty one).

    Yields
    ------
    Path
        Where to write. On an exception (``KeyboardInterrupt`` included) it is
        removed and ``path`` is left untouched; a block that writes nothing there
        raises ``FileNotFoundError`` at the rename.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}-{secrets.token_hex(3)}{path.suffix}")
    try:
        yield tmp
        if fsync and tmp.is_file():
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns ``path``."""
    return write_bytes(path, text.encode())
