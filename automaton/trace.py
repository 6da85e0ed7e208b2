"""Traces on the hybrid time domain.

A :class:`Trace` holds the communication times ``t`` (K,), every recorded
signal (K, n), for each hybrid automaton its mode index and jump counter ``j``
at each time (so a sample is a point ``(t, j, mode)`` of the hybrid time
domain), and the list of jumps with the edge taken and the guard value.
It saves to and loads from ``.npz`` and ``.csv`` (the jumps of a CSV trace go
to a sibling ``<stem>.jumps.csv``).
"""

from __future__ import annotations

import csv
import functools
import json
import zipfile
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .exceptions import ParameterError

__all__ = ["Jump", "Trace"]


def _load_errors(kind: str):
    """Turn any failure to read a trace file (missing, truncated, another format) into one
    ParameterError that names the path."""
    def wrap(load):
        @functools.wraps(load)
        def checked(cls, path):
            try:
                return load(cls, path)
            except ParameterError:
                raise
            except (OSError, ValueError, KeyError, IndexError, EOFError, StopIteration,
                    zipfile.BadZipFile, zlib.error) as exc:
                raise ParameterError(f"`path` {str(path)!r} is not a readable hycosim {kind} "
                                     f"trace: {type(exc).__name__}: {exc}") from None
        return checked
    return wrap


@dataclass(frozen=True)
class Jump:
    """One discrete transition of a hybrid automaton."""

    block: str      #: the automaton's block name
    t: float        #: time of the jump
    j: int          #: jump counter after the jump
    edge: str       #: edge name
    source: str     #: mode left
    target: str     #: mode entered
    guard: float    #: guard value at the jump (signed distance past the threshold)
    instance: int | None = None  #: the instance of a :class:`~automaton.family.HybridFamily`


@dataclass
class Trace:
    """Recorded signals of one run on the hybrid time domain."""

    t: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    modes: dict[str, np.ndarray] = field(default_factory=dict)
    jump_counts: dict[str, np.ndarray] = field(default_factory=dict)
    mode_names: dict[str, list[str]] = field(default_factory=dict)
    jumps: list[Jump] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            from .exceptions import did_you_mean
            raise KeyError(f"no signal {name!r} in the trace{did_you_mean(name, self.signals)}") \
                from None

    def __len__(self) -> int:
        return len(self.t)

    def truncated(self, k: int) -> "Trace":
        """The first ``k`` samples (used for the partial trace of a failed run)."""
        return Trace(self.t[:k].copy(), {n: v[:k].copy() for n, v in self.signals.items()},
                     {n: v[:k].copy() for n, v in self.modes.items()},
                     {n: v[:k].copy() for n, v in self.jump_counts.items()},
                     dict(self.mode_names), list(self.jumps), dict(self.meta))

    # -- npz ----------------------------------------------------------------------------------
    def save_npz(self, path: str | Path) -> Path:
        """Save as ``.npz``; returns the path written."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {"t": self.t}
        arrays.update(self.signals)
        for n, v in self.modes.items():
            arrays[f"{n}.mode"] = v
        for n, v in self.jump_counts.items():
            arrays[f"{n}.j"] = v
        header = {"signals": list(self.signals), "modes": list(self.modes),
                  "mode_names": self.mode_names, "jumps": [asdict(j) for j in self.jumps],
                  "meta": self.meta}
        arrays["__trace__"] = np.array(json.dumps(header, default=_jsonable))
        np.savez_compressed(path, **arrays)
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    @classmethod
    @_load_errors(".npz")
    def load_npz(cls, path: str | Path) -> "Trace":
        """Load a trace saved by :meth:`save_npz`."""
        with np.load(path, allow_pickle=False) as z:
            if "__trace__" not in z:
                raise ParameterError(f"`path` {str(path)!r} is not a hycosim trace (no header).")
            h = json.loads(str(z["__trace__"]))
            return cls(z["t"], {n: z[n] for n in h["signals"]},
                       {n: z[f"{n}.mode"] for n in h["modes"]},
                       {n: z[f"{n}.j"] for n in h["modes"]},
                       h["mode_names"], [Jump(**j) for j in h["jumps"]], h["meta"])

    # -- csv ----------------------------------------------------------------------------------
    def save_csv(self, path: str | Path) -> Path:
        """Save as CSV: a column ``t``, one column per signal component
        (``name[i]``), ``name.mode`` and ``name.j`` per automaton; jumps go to
        ``<stem>.jumps.csv``."""
        path = Path(path)
        cols, header = [self.t[:, None]], ["t"]
        for n, v in self.signals.items():
            v2 = v.reshape(len(self.t), -1)
            cols.append(v2)
            header += [f"{n}[{i}]" for i in range(v2.shape[1])]
        for n in self.modes:
            m, j = self.modes[n], self.jump_counts[n]
            if m.ndim == 1:
                cols += [m[:, None], j[:, None]]
                header += [f"{n}.mode", f"{n}.j"]
            else:  # a family: one mode and jump counter column per instance
                cols += [m, j]
                header += [f"{n}[{i}].mode" for i in range(m.shape[1])]
                header += [f"{n}[{i}].j" for i in range(m.shape[1])]
        data = np.hstack(cols) if cols else np.zeros((0, 0))
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows(data.tolist())
        jpath = path.with_name(path.stem + ".jumps.csv")
        with open(jpath, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["block", "t", "j", "edge", "source", "target", "guard", "instance"])
            for j in self.jumps:
                w.writerow([j.block, repr(j.t), j.j, j.edge, j.source, j.target, repr(j.guard),
                            "" if j.instance is None else j.instance])
        return path

    @classmethod
    @_load_errors("CSV")
    def load_csv(cls, path: str | Path) -> "Trace":
        """Load a trace saved by :meth:`save_csv` (signals as (K, n) arrays;
        mode names are not stored in CSV)."""
        path = Path(path)
        with open(path, newline="") as fh:
            header = next(csv.reader(fh))
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        signals: dict[str, list[int]] = {}
        modes, jcount = {}, {}
        fam_modes: dict[str, list[int]] = {}
        fam_j: dict[str, list[int]] = {}
        for i, col in enumerate(header[1:], start=1):
            if col.endswith("].mode") or col.endswith("].j"):
                base = col[:col.rindex("[")]
                (fam_modes if col.endswith(".mode") else fam_j).setdefault(base, []).append(i)
            elif col.endswith("]") and "[" in col:
                signals.setdefault(col[:col.rindex("[")], []).append(i)
            elif col.endswith(".mode"):
                modes[col[:-5]] = data[:, i].astype(int)
            elif col.endswith(".j"):
                jcount[col[:-2]] = data[:, i].astype(int)
        modes.update({n: data[:, idx].astype(int) for n, idx in fam_modes.items()})
        jcount.update({n: data[:, idx].astype(int) for n, idx in fam_j.items()})
        jumps = []
        jpath = path.with_name(path.stem + ".jumps.csv")
        if jpath.exists():
            with open(jpath, newline="") as fh:
                for row in csv.DictReader(fh):
                    inst = row.get("instance") or None
                    jumps.append(Jump(row["block"], float(row["t"]), int(row["j"]), row["edge"],
                                      row["source"], row["target"], float(row["guard"]),
                                      None if inst is None else int(inst)))
        return cls(data[:, 0], {n: data[:, idx] for n, idx in signals.items()}, modes, jcount,
                   {}, jumps, {})


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
