"""The sweep's row store (``runs.jsonl``) and its tables (``runs.csv``, ``runs.parquet``)."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

from automaton.atomic import atomic_path
from automaton.exceptions import ParameterError


class RowStore:
    """``runs.jsonl``: one JSON line appended (and fsynced) per finished run.

    A torn last line (a writer killed mid-write) is dropped when the store is
    opened, so every row read back is whole. One writer per directory: the
    store holds an exclusive lock on ``.lock`` while open.
    """

    def __init__(self, out: Path):
        import fcntl

        self.path = out / "runs.jsonl"
        self._lock = open(out / ".lock", "w")  # noqa: SIM115 - held while the store is open
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._lock.close()
            raise ParameterError(f"`--out` {str(out)!r} is in use by another sweep.") from None
        rows, good = self.read()
        if self.path.is_file() and good != self.path.stat().st_size:
            with open(self.path, "r+b") as fh:
                fh.truncate(good)
        self.rows = rows
        self._fh = open(self.path, "ab", buffering=0)  # noqa: SIM115 - appended to per run

    def read(self) -> tuple[list[dict], int]:
        """The whole rows in the file and the byte length they take."""
        rows: list[dict] = []
        good = 0
        if self.path.is_file():
            for line in self.path.read_bytes().splitlines(keepends=True):
                try:
                    if not line.endswith(b"\n"):
                        raise ValueError("torn line")
                    rows.append(json.loads(line))
                except ValueError:
                    break
                good += len(line)
        return rows, good

    def append(self, row: dict) -> None:
        # One unbuffered write of the whole line: a Ctrl-C lands before or after it.
        self._fh.write((json.dumps(row) + "\n").encode())
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()
        self._lock.close()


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


