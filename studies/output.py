"""Output folders a command owns: one writer, no mixing of two runs, atomic files.

``hycosim run``, ``hycosim study`` and ``hycosim stability`` write their ``--out``
through :class:`OutputDir`:

- **One writer.** The command holds an exclusive lock on ``<out>/.hycosim.lock``
  (:mod:`filelock`: ``flock`` on Linux and macOS, ``msvcrt.locking`` on Windows)
  for as long as it runs; a second command on the same folder fails at once.
  The lock dies with its process, so a killed run leaves no stale lock.
- **No mixing.** A folder holding an earlier run's results (its
  ``.hycosim-files`` manifest, or any name the command writes) is refused
  unless ``force``; with ``force`` every file of the earlier run is deleted when
  the new results are committed, so the folder never holds parts of two runs, and
  only by complete results: an interrupted run leaves the earlier run's in place
  (:meth:`OutputDir.commit` with ``complete=False``).
- **Atomic files.** Everything is written into a staging folder inside
  ``<out>`` (same file system) and moved into place with ``os.replace`` by
  :meth:`OutputDir.commit`, the ``last`` name (``summary.json``) after all the
  others: no reader ever sees a truncated file under its final name, and an
  interrupted write leaves only the staging folder, which the next writer
  removes.

A run's folder is filled by :func:`save_run` (the trace in the formats of
:func:`parse_formats`, the figures, ``summary.json`` last).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import time
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from filelock import FileLock, Timeout
from hycosim.automaton.exceptions import HycosimError, ParameterError
from hycosim.automaton.jsonsafe import finite, json_default

if TYPE_CHECKING:
    from hycosim.automaton import Trace

    from .builder import RunInfo

__all__ = ["OutputDir", "link_latest", "new_run_folder", "parse_formats", "provenance", "save_run",
           "shown", "strict_json", "write_json"]

LOCK_NAME = ".hycosim.lock"
MANIFEST_NAME = ".hycosim-files"
_STAGING_PREFIX = ".staging-"


def strict_json(data: Any) -> str:
    """Strict JSON text of ``data``: NaN and inf become ``null`` (never ``Infinity``).

    Indented two spaces; a large document (a summary of thousands of agents) is
    indented at its top level only, each value on one line: that text comes from
    json's C encoder, without a Python step per number.
    """
    if isinstance(data, dict):  # each top-level value encoded once, by json's C encoder
        try:  # the common case, every number finite: the encoder checks it
            parts = [(json.dumps(str(k)), json.dumps(v, allow_nan=False, default=json_default))
                     for k, v in data.items()]
        except ValueError:
            data = finite(data)
            parts = [(json.dumps(str(k)), json.dumps(v, allow_nan=False))
                     for k, v in data.items()]
        if sum(len(v) for _, v in parts) >= 200_000:
            return "{\n" + ",\n".join(f"  {k}: {v}" for k, v in parts) + "\n}"
        return json.dumps(json.loads("{" + ", ".join(f"{k}: {v}" for k, v in parts) + "}"),
                          indent=2)
    try:
        compact = json.dumps(data, allow_nan=False, default=json_default)
    except ValueError:
        compact = json.dumps(finite(data), allow_nan=False)
    return json.dumps(json.loads(compact), indent=2)


def write_json(path: Path, data: Any) -> Path:
    """Write ``strict_json(data)`` to ``path`` atomically (temporary name, then rename)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(strict_json(data))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


class OutputDir:
    """Own the output folder ``path`` of one command (see the module docstring).

    Parameters
    ----------
    path : str or Path
        The folder (created if missing).
    owned : iterable of str
        The names the command writes at the top of the folder; any of them
        present marks the folder as used.
    force : bool
        Replace an earlier run's results instead of refusing.
    option : str
        How the folder was given (for messages), e.g. ``"--out"``.
    last : str, optional
        The name moved into place after all others (the run's status file).
    fresh : bool
        ``path`` was just made for this command (:func:`new_run_folder`): an
        exception removes it as if this object had created it.
    staging : str, optional
        A fixed name for the staging folder, which is kept when the command ends
        without committing (an interrupt, an error, ``kill -9``): a resumable
        command's finished work (``hycosim study``'s), which a later command on the
        folder finds there and goes on from. Without it the staging folder is
        ``.staging-<pid>``, removed on any end and by the next writer.

    Use as a context manager: the lock is taken on entry; on a normal exit the
    staged files are committed, on an exception they are discarded and an
    earlier run's results stay as they were, and so does the folder: one this
    command created is removed again (with its lock file) if nothing else came
    into it, so bad input found late leaves no empty folder behind.
    """

    def __init__(self, path: str | Path, owned: Iterable[str], *, force: bool = False,
                 option: str = "--out", last: str | None = None, fresh: bool = False,
                 staging: str | None = None):
        if not str(path).strip():
            raise ParameterError(f"`{option}` must name a folder; got {str(path)!r}.")
        self.path, self.owned, self.force = Path(path), set(owned), bool(force)
        self.option, self.last = option, last
        self._lock: FileLock | None = None
        self.staging: Path = self.path / (staging or f"{_STAGING_PREFIX}{os.getpid()}")
        self._keep = staging is not None  # the staging folder outlives an uncommitted end
        self._moved = False  # the staged files were moved into place
        self.committed = False
        #: An incomplete result was not committed over the earlier run's (:meth:`commit`).
        self.kept_old = False
        self._made: list[Path] = []  # what open() created: the lock file, then the folder
        self._fresh = bool(fresh)

    def _where(self) -> str:
        return f"`{self.option}` {shown(self.path)}"

    def open(self) -> OutputDir:
        """Create the folder, take the lock, refuse a used folder, prepare the staging folder."""
        try:
            is_file = self.path.exists() and not self.path.is_dir()
        except OSError as exc:  # a name too long for the file system, say
            raise ParameterError(f"{self._where()} cannot be used: "
                                 f"{exc.strerror or exc}.") from None
        if is_file:
            raise ParameterError(f"{self._where()} exists and is not a folder.")
        lock_path = self.path / LOCK_NAME
        lock = FileLock(lock_path, timeout=0)
        made = [p for p in (lock_path, self.path) if not p.exists() or
                (self._fresh and p == self.path)]
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            lock.acquire()
        except Timeout:
            raise HycosimError(f"{self._where()} is being written by another hycosim command "
                               f"(pid {_holder(lock_path)}); wait for it or choose another "
                               f"folder.") from None
        except OSError as exc:
            raise ParameterError(f"{self._where()} cannot be written: "
                                 f"{exc.strerror or exc}.") from None
        self._lock, self._made = lock, made
        try:
            _write_holder(lock_path)
            used = sorted(self._previous() - {MANIFEST_NAME})
            if used and not self.force:
                raise ParameterError(f"{self._where()} holds the results of an earlier run "
                                     f"({', '.join(used[:4])}{', ...' if len(used) > 4 else ''});"
                                     f" pass --force to replace them, or choose another folder.")
            for stale in self.path.glob(f"{_STAGING_PREFIX}*"):  # from writers that died
                shutil.rmtree(stale, ignore_errors=True)
            self.staging.mkdir(exist_ok=self._keep)
        except BaseException:
            self.close()
            self.discard()
            raise
        return self

    def _previous(self) -> set[str]:
        """Names of the earlier run present in the folder: its manifest and the owned names."""
        names = set(self.owned)
        manifest = self.path / MANIFEST_NAME
        if manifest.is_file():
            try:
                names |= set(json.loads(manifest.read_text()))
            except (ValueError, OSError):
                pass
            names.add(MANIFEST_NAME)
        return {n for n in names if "/" not in n and n not in ("", ".", "..")
                and (self.path / n).exists()}

    def commit(self, complete: bool = True) -> None:
        """Delete the earlier run's files and move the staged ones into place.

        With ``complete`` False (an interrupted run) an earlier run's results are not
        replaced: the staged files are dropped and :attr:`kept_old` is set, so that a
        ``--force`` stopped part-way leaves the earlier result as it was."""
        new = sorted(p.name for p in self.staging.iterdir())
        old = self._previous()
        if not complete and old - {MANIFEST_NAME}:
            self.kept_old = self.committed = True
            return
        if self.last in old:  # the status file goes first, so no old status outlives the rest
            (self.path / self.last).unlink()
        for name in old - {MANIFEST_NAME}:
            _remove(self.path / name)
        write_json(self.path / MANIFEST_NAME, new)
        for name in sorted(new, key=lambda n: n == self.last):
            os.replace(self.staging / name, self.path / name)
        self.committed = self._moved = True

    def close(self) -> None:
        """Remove what is left of the staging folder (a kept one only once committed, or
        when empty) and release the lock."""
        if not self._keep or self._moved:
            shutil.rmtree(self.staging, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):  # not empty: the work is kept
                self.staging.rmdir()
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> OutputDir:  # noqa: PYI034
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None and not self.committed:
                self.commit()
        finally:
            self.close()
            if not self.committed:
                self.discard()

    def discard(self) -> None:
        """After :meth:`close` without a commit: remove the lock file and the folder if
        :meth:`open` created them and nothing else is in the folder."""
        made, self._made = self._made, []
        if self.path in made and any(p.name != LOCK_NAME for p in self.path.iterdir()):
            return
        for p in made:
            try:
                p.rmdir() if p == self.path else p.unlink()
            except OSError:  # another writer came in meanwhile: its folder now
                return


def shown(path: str | Path, keep: int = 120) -> str:
    """``repr`` of a path for a message, its middle cut when it is longer than ``keep``
    characters (with its length), so that a 100 000-character name stays one line."""
    text = str(path)
    if len(text) <= keep:
        return repr(text)
    return f"{text[:keep // 2]!r}...{text[-keep // 4:]!r} ({len(text)} characters)"


def new_run_folder(name: str, root: str | Path = "runs") -> Path:
    """Create and return a new folder ``root/<name>-<YYYYmmdd-HHMMSS>`` (``-2``, ``-3``...
    when that second already has one): where a command writes without ``--out``; a name
    is cut to 100 characters (a file system takes 255 bytes a name)."""
    root = Path(root)
    plain_name = re.sub(r'[^A-Za-z0-9._-]+', '_', name).strip('.')[:100]
    stem = f"{plain_name or 'run'}-{time.strftime('%Y%m%d-%H%M%S')}"
    k = 1
    while True:
        path = root / (stem if k == 1 else f"{stem}-{k}")
        try:
            path.mkdir(parents=True)
            return path
        except FileExistsError:
            k += 1


def link_latest(path: Path, name: str = "latest") -> Path | None:
    """Point ``<parent of path>/<name>`` at ``path`` (a relative symbolic link, replaced
    atomically); None where that cannot be: Windows without the symlink privilege, or a
    real folder of that name (an earlier version's ``runs/latest``), which is left alone."""
    path = Path(path)
    link, tmp = path.parent / name, path.parent / f".{name}-{os.getpid()}"
    if link.exists() and not link.is_symlink():
        return None
    try:
        tmp.unlink(missing_ok=True)
        os.symlink(path.name, tmp, target_is_directory=True)
        os.replace(tmp, link)
    except OSError:
        if tmp.is_symlink():
            tmp.unlink()
        return None
    return link


def provenance(argv: list[str] | None) -> dict:
    """What a run folder records about how it was made: hycosim's version, the command
    line (``argv`` after ``hycosim``; None when not called from the command line), the
    date (UTC), Python and the platform."""
    import platform
    import shlex
    from datetime import datetime, timezone

    from hycosim.studies import version

    return {"hycosim": version(),
            "command": None if argv is None else shlex.join(["hycosim", *argv]),
            "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "python": platform.python_version(), "platform": platform.platform()}


def _write_holder(lock_path: Path) -> None:
    """Write our pid into the lock file, for the message of a writer that finds it locked.
    Windows locks the file's first byte against everyone, so there the pid stays unknown."""
    try:
        with open(lock_path, "r+b") as fh:
            fh.truncate(0)
            fh.write(str(os.getpid()).encode())
    except OSError:
        pass


def _holder(lock_path: Path) -> str:
    """The pid the holder of ``lock_path`` wrote, or ``?``."""
    try:
        return lock_path.read_bytes()[:32].decode(errors="replace").strip() or "?"
    except OSError:
        return "?"


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def parse_formats(text: str) -> tuple[str, ...]:
    """``"npz,csv"`` -> ``("npz", "csv")``, each checked against :data:`automaton.trace.FORMATS`."""
    from hycosim.automaton.exceptions import ParameterError
    from hycosim.automaton.trace import FORMATS

    fmts = tuple(dict.fromkeys(f.strip().lower() for f in text.split(",") if f.strip()))
    bad = [f for f in fmts if f not in FORMATS]
    if not fmts or bad:
        raise ParameterError(f"`--format` must be a comma-separated list of {', '.join(FORMATS)}; "
                             f"got {text!r}.")
    if "parquet" in fmts:  # fail before the run, not after it
        from hycosim.automaton.trace import _optional

        _optional("pandas", "parquet")
        _optional("pyarrow", "parquet")
    return fmts


def save_run(out: Path, trace: Trace, summary: dict, info: RunInfo | None,
             figures: bool | str = "overview", formats: tuple[str, ...] = ("npz",)) -> None:
    """Write the trace in ``formats`` (``trace.npz``, ``trace.csv`` with its
    ``.jumps.csv`` and ``.signals.json``, ``trace.mat``, ``trace.parquet``), the
    figures (``"overview"``, ``"all"`` or False: see :func:`studies.figures.run_figures`;
    True means the overview; with ``info`` None, a model's run, the overview of
    :func:`studies.model.model_figures`) and, last, ``summary.json`` (strict JSON) into the folder
    ``out``. For a
    folder that is locked, never mixed and filled atomically, write into
    :class:`studies.output.OutputDir`'s ``staging`` (as ``hycosim run`` does).

    The trace is written before the figures, so a ``KeyboardInterrupt`` while they
    are drawn (``hycosim run`` raises it for SIGINT and SIGTERM) leaves the trace and
    ``summary.json`` (with ``"figures": "interrupted"``, no figures) and propagates."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for fmt in formats:
        trace.save(out / "trace", fmt)
    if figures:
        from .figures import plt, run_figures

        try:
            if info is None:  # a model's run (studies.model): its signals against time
                from .model import model_figures

                model_figures(out / "figures", trace, summary)
            else:
                run_figures(out / "figures", trace, summary, info,
                            "overview" if figures is True else figures)
        except KeyboardInterrupt:  # a signal while drawing: the run is kept, the figures not
            plt().close("all")
            shutil.rmtree(out / "figures", ignore_errors=True)
            summary["figures"] = "interrupted"
            write_json(out / "summary.json", summary)
            raise
    write_json(out / "summary.json", summary)
