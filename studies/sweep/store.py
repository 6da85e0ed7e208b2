"""The sweep's row store (``runs.jsonl``) and its tables (``runs.csv``, ``runs.parquet``)."""

from __future__ import annotations

import contextlib
import csv
import errno
import json
import os
import signal
from pathlib import Path

from hycosim.automaton.atomic import atomic_path
from hycosim.automaton.exceptions import ParameterError

#: The keys every stored row has.
ROW_KEYS = ("key", "case", "seed", "status")


@contextlib.contextmanager
def _signals_held():
    """SIGINT and SIGTERM wait until the block ends (a row is written whole or not at all)."""
    held = {signal.SIGINT, signal.SIGTERM}
    if not hasattr(signal, "pthread_sigmask"):  # Windows: no signal masks
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class RowStore:
    """``runs.jsonl``: one JSON line per finished run, appended and fsynced as its batch
    finishes (:meth:`extend`; one fsync a batch, not one a run).

    A torn last line (a writer killed mid-write) is dropped when the store is
    opened, so every row read back is whole. A damaged line before the last (not
    JSON, or a row without ``key``, ``case``, ``seed`` or ``status``, as a bad
    byte or a hand edit leaves it) raises :class:`ParameterError` naming its line:
    no row after it is dropped. Every append is checked: a short write is
    completed, a failing one (a full disk) cuts the file back to its last whole
    row and raises ``OSError`` saying how many rows are stored. One writer per
    directory: the store holds an exclusive lock on ``.lock`` while open.
    """

    def __init__(self, out: Path):
        from filelock import FileLock, Timeout  # flock or msvcrt: any OS

        self.path = out / "runs.jsonl"
        self._lock = FileLock(out / ".lock", timeout=0)  # held while the store is open
        try:
            self._lock.acquire()
        except Timeout:
            raise ParameterError(f"`--out` {str(out)!r} is in use by another sweep.") from None
        try:
            rows, good = self.read()
            if self.path.is_file() and good != self.path.stat().st_size:
                with open(self.path, "r+b") as fh:
                    fh.truncate(good)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        except BaseException:
            self._lock.release()
            raise
        self.rows, self._size = rows, good

    def read(self) -> tuple[list[dict], int]:
        """The whole rows in the file and the byte length they take (a torn last line
        left out); blank lines are skipped."""
        rows: list[dict] = []
        good = 0
        if not self.path.is_file():
            return rows, good
        lines = self.path.read_bytes().splitlines(keepends=True)
        for n, line in enumerate(lines, 1):
            if not line.endswith(b"\n"):
                break  # torn: the last line, cut by a writer that was killed
            good += len(line)
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except ValueError as exc:
                why = f"not JSON: {exc}"
            else:
                missing = [f"`{k}`" for k in ROW_KEYS if k not in row] \
                    if isinstance(row, dict) else []
                why = "not a JSON object" if not isinstance(row, dict) else \
                    f"no {', '.join(missing)}" if missing else ""
            if why:
                raise ParameterError(
                    f"`--out` {str(self.path.parent)!r}: {self.path.name} line {n} of "
                    f"{len(lines)} is not a whole row ({why}); nothing was dropped: mend or "
                    f"delete that line (the run of a deleted row is run again by --resume).")
            rows.append(row)
        return rows, good

    def append(self, row: dict) -> None:
        """Append ``row`` as one line and fsync it; see the class docstring for failures."""
        self.extend([row])

    def extend(self, rows: list[dict]) -> None:
        """Append ``rows`` (a batch's), one line each, with one write and one fsync: all
        of them are stored or, on a failure, none (the file is cut back to its last whole
        row, as for :meth:`append`)."""
        if not rows:
            return
        data = "".join(json.dumps(row) + "\n" for row in rows).encode()
        with _signals_held():
            done = stalls = 0
            try:
                while done < len(data):
                    n = os.write(self._fd, data[done:])  # a short write: write the rest
                    done += n
                    stalls = 0 if n else stalls + 1
                    if stalls > 3:
                        raise OSError(errno.ENOSPC, "no byte written after 4 tries")
                os.fsync(self._fd)
            except OSError as exc:
                with contextlib.suppress(OSError):  # leave no torn line behind
                    os.ftruncate(self._fd, self._size)
                raise OSError(f"writing a row to {str(self.path)!r} failed "
                              f"({exc.strerror or exc}); the sweep stopped with "
                              f"{len(self.rows)} rows stored, each whole: free space and run it "
                              f"again with --resume.") from None
        self._size += len(data)
        self.rows.extend(rows)

    def close(self) -> None:
        os.close(self._fd)
        self._lock.release()


def _columns(rows: list[dict], varied: list[str]) -> list[str]:
    first = ["case", "seed", "status", *varied, "wall_time_s", "cpu_time_s"]
    rest = []
    for r in rows:
        for k in r:
            if k not in first and k not in rest and k not in ("error", "key"):
                rest.append(k)
    return [*first, *rest, "error", "key"]


def _cell(v):
    """A table cell: lists (a varied vector key) as JSON text."""
    return json.dumps(v) if isinstance(v, (list, dict)) else v


def write_tables(out: Path, rows: list[dict], varied: list[str]) -> list[Path]:
    """``runs.csv`` and, with pyarrow, ``runs.parquet``, each replaced atomically."""
    cols = _columns(rows, varied)
    table = [{c: _cell(r.get(c)) for c in cols} for r in rows]

    with atomic_path(out / "runs.csv") as p, open(p, "w", newline="") as fh:
        w = csv.DictWriter(fh, cols)
        w.writeheader()
        w.writerows(table)
    written = [out / "runs.csv"]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return written
    arrays = {}
    for c in cols:
        vals = [r[c] for r in table]
        kinds = {type(v) for v in vals if v is not None}
        if kinds <= {int, float} and float in kinds:
            vals = [None if v is None else float(v) for v in vals]
        elif len(kinds) > 1:
            vals = [None if v is None else str(v) for v in vals]
        arrays[c] = pa.array(vals)
    with atomic_path(out / "runs.parquet") as p:
        pq.write_table(pa.table(arrays), p)
    return [*written, out / "runs.parquet"]


