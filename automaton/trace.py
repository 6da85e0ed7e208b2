"""Traces on the hybrid time domain.

A :class:`Trace` holds the communication times ``t`` (K,), every recorded
signal (K, n), for each hybrid automaton its mode index and jump counter ``j``
at each time (so a sample is a point ``(t, j, mode)`` of the hybrid time
domain), and the list of jumps with the edge taken and the guard value. Each
signal may carry names and units for its components (:meth:`Trace.set_labels`).

Formats
-------
``.npz``
    Everything, exactly (:meth:`Trace.save_npz`, uncompressed unless asked;
    :meth:`Trace.load_npz` reads either).
``.csv``
    A ``time`` column, then one column per component, headed by its name and
    unit (``agent0.phi [rad]``), then ``<automaton>.mode`` and
    ``<automaton>.j``; the jumps go to ``<stem>.jumps.csv`` and the grouping of
    columns into signals to ``<stem>.signals.json``, so
    :meth:`Trace.load_csv` rebuilds the trace (it also reads the older format
    whose first column is ``t``).
``.mat``
    :meth:`Trace.save_mat`, MATLAB names by :func:`matlab_name`.
``pandas`` / ``xarray`` / ``.parquet``
    :meth:`Trace.to_pandas` (and back, :meth:`Trace.from_pandas`),
    :meth:`Trace.to_xarray`, :meth:`Trace.save_parquet`; these need the
    optional extras ``hycosim[pandas]``, ``hycosim[xarray]``,
    ``hycosim[parquet]``.
"""

from __future__ import annotations

import functools
import json
import re
import zipfile
import zlib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from .exceptions import HycosimError, ParameterError

__all__ = ["FORMATS", "Jump", "Trace", "matlab_name"]

#: The file formats of :meth:`Trace.save`.
FORMATS = ("npz", "csv", "mat", "parquet")
_CSV_FORMAT = "hycosim-csv-2"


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
    """Recorded signals of one run on the hybrid time domain.

    Attributes
    ----------
    t : ndarray (K,)
        Communication times, s.
    signals : dict of str to ndarray (K, n)
        The recorded signals.
    modes, jump_counts : dict of str to ndarray (K,)
        Mode index and jump counter of each hybrid automaton.
    mode_names : dict of str to list of str
    jumps : list of Jump
    meta : dict
        Step, scheme, wall time and what else the writer adds.
    labels : dict of str to list of str
        Per signal, the name of each component as it appears in CSV, pandas,
        xarray and MATLAB files (default ``name[i]``); see :meth:`set_labels`.
    units : dict of str to list of str
        Per signal, the unit of each component (``""``: none given).
    """

    t: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    modes: dict[str, np.ndarray] = field(default_factory=dict)
    jump_counts: dict[str, np.ndarray] = field(default_factory=dict)
    mode_names: dict[str, list[str]] = field(default_factory=dict)
    jumps: list[Jump] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)
    labels: dict[str, list[str]] = field(default_factory=dict)
    units: dict[str, list[str]] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            from .exceptions import did_you_mean
            raise KeyError(f"no signal {name!r} in the trace{did_you_mean(name, self.signals)}") \
                from None

    def __len__(self) -> int:
        return len(self.t)

    def truncated(self, k: int) -> Trace:
        """The first ``k`` samples (used for the partial trace of a failed run)."""
        return Trace(self.t[:k].copy(), {n: v[:k].copy() for n, v in self.signals.items()},
                     {n: v[:k].copy() for n, v in self.modes.items()},
                     {n: v[:k].copy() for n, v in self.jump_counts.items()},
                     dict(self.mode_names), list(self.jumps), dict(self.meta),
                     dict(self.labels), dict(self.units))

    # -- names and units ----------------------------------------------------------------------
    def width(self, name: str) -> int:
        """Number of components of signal ``name``."""
        v = self[name]
        return 1 if v.ndim == 1 else int(np.prod(v.shape[1:]))

    def set_labels(self, name: str, labels=None, units=None) -> None:
        """Name the components of signal ``name`` and give their units.

        Parameters
        ----------
        name : str
            A recorded signal.
        labels : sequence of str, optional
            One column name per component (e.g. ``agent0.phi``), unique in the
            trace, without ``[`` or ``]``.
        units : str or sequence of str, optional
            One unit per component, or one for all (``"rad"``).

        Nothing changes if a check fails. To label many signals, use
        :meth:`set_labels_many`: each call here checks against every label in the trace.
        """
        self.set_labels_many({name: (labels, units)})

    def set_labels_many(self, spec: dict[str, tuple[Any, Any]]) -> None:
        """:meth:`set_labels` for many signals, ``spec`` mapping each to ``(labels, units)``.

        The same as calling :meth:`set_labels` for each in turn, except that
        nothing changes if any check fails, and that the labels already in the
        trace are gathered once rather than per signal (the 7 signals of each of
        1024 agents: 0.07 s, against 6 s one by one).
        """
        owner = {c: s for s, lab in self.labels.items() for c in lab}
        new_labels: dict[str, list[str]] = {}
        new_units: dict[str, list[str]] = {}
        for name, (labels, units) in spec.items():
            n = self.width(name)
            if labels is not None:
                labels = [str(x) for x in labels]
                if len(labels) != n or len(set(labels)) != n:
                    raise ParameterError(f"`labels` for signal {name!r} must be {n} distinct "
                                         f"names; got {labels!r}.")
                bad = [x for x in labels if not x or any(c in x for c in "[],\n")]
                if bad:
                    raise ParameterError(f"`labels` for signal {name!r} must be non-empty and "
                                         f"free of '[', ']' and ','; got {bad!r}.")
                # Default names ``name[i]`` hold brackets, which labels cannot: only other
                # labels can clash.
                clash = sorted({c for c in labels if owner.get(c, name) != name})
                if clash:
                    raise ParameterError(f"`labels` for signal {name!r}: {clash} already name "
                                         f"components of other signals.")
                for c in self.labels.get(name, ()):
                    del owner[c]
                owner.update(dict.fromkeys(labels, name))
                new_labels[name] = labels
            if units is not None:
                units = [units] * n if isinstance(units, str) else [str(x) for x in units]
                if len(units) != n or any(c in x for x in units for c in "[],\n"):
                    raise ParameterError(f"`units` for signal {name!r} must be one str or {n} "
                                         f"of them, free of '[', ']' and ','; got {units!r}.")
                new_units[name] = units
        self.labels.update(new_labels)
        self.units.update(new_units)

    def columns(self, name: str) -> list[str]:
        """Column names of the components of signal ``name``."""
        lab = self.labels.get(name)
        return list(lab) if lab is not None else [f"{name}[{i}]" for i in range(self.width(name))]

    def unit_list(self, name: str) -> list[str]:
        """Units of the components of signal ``name`` (``""`` when none is given)."""
        return list(self.units.get(name) or [""] * self.width(name))

    def _flat(self, name: str) -> np.ndarray:
        return self.signals[name].reshape(len(self.t), -1)

    def _mode_cols(self, n: str) -> tuple[list[str], list[str], np.ndarray, np.ndarray]:
        """Column names and (K, w) arrays of automaton ``n``'s modes and jump counters:
        one column each, or one per instance for a family (modes of shape (K, N))."""
        m, j = self.modes[n], self.jump_counts[n]
        if m.ndim == 1:
            return [f"{n}.mode"], [f"{n}.j"], m[:, None], j[:, None]
        w = m.shape[1]
        return ([f"{n}.mode[{i}]" for i in range(w)], [f"{n}.j[{i}]" for i in range(w)],
                m.reshape(len(self.t), w), j.reshape(len(self.t), w))

    def _header(self) -> dict:
        return {"signals": list(self.signals), "modes": list(self.modes),
                "mode_widths": {n: 0 if v.ndim == 1 else v.shape[1]
                                for n, v in self.modes.items()},
                "mode_names": self.mode_names, "jumps": [_jump_dict(j) for j in self.jumps],
                "meta": self.meta, "labels": self.labels, "units": self.units}

    # -- npz ----------------------------------------------------------------------------------
    def save_npz(self, path: str | Path, compress: bool = False) -> Path:
        """Save as ``.npz``; returns the path written.

        Parameters
        ----------
        path : str or Path
            The file (``.npz`` is appended if missing).
        compress : bool
            Deflate the arrays (``np.savez_compressed``). Off by default: noisy
            float signals shrink by about a quarter only, for some twenty times
            the write time. :meth:`load_npz` reads both.
        """
        path = Path(path)
        arrays: dict[str, np.ndarray] = {"t": self.t}
        arrays.update(self.signals)
        for n, v in self.signals.items():
            if v.dtype == object:  # String/Binary ports: numpy text, which loads unpickled
                # (bytes as numpy bytes_, which drop trailing NUL bytes)
                arrays[n] = np.array(v.tolist(), dtype=bytes if v.size and
                                     isinstance(v.flat[0], bytes) else str)
        for n, v in self.modes.items():
            arrays[f"{n}.mode"] = v
        for n, v in self.jump_counts.items():
            arrays[f"{n}.j"] = v
        arrays["__trace__"] = np.array(json.dumps(self._header(), default=_jsonable))
        (np.savez_compressed if compress else np.savez)(path, **arrays)  # type: ignore[arg-type]
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    @classmethod
    @_load_errors(".npz")
    def load_npz(cls, path: str | Path) -> Trace:
        """Load a trace saved by :meth:`save_npz`."""
        with np.load(path, allow_pickle=False) as z:
            if "__trace__" not in z:
                raise ParameterError(f"`path` {str(path)!r} is not a hycosim trace (no header).")
            h = json.loads(str(z["__trace__"]))
            return cls(z["t"], {n: z[n] for n in h["signals"]},
                       {n: z[f"{n}.mode"] for n in h["modes"]},
                       {n: z[f"{n}.j"] for n in h["modes"]},
                       h["mode_names"], [Jump(**j) for j in h["jumps"]], h["meta"],
                       h.get("labels", {}), h.get("units", {}))

    # -- csv ----------------------------------------------------------------------------------
    def save_csv(self, path: str | Path) -> Path:
        """Save as CSV (see the module docstring): columns ``time``, one per signal
        component headed ``name [unit]``, ``name.mode`` and ``name.j`` per
        automaton; the jumps go to ``<stem>.jumps.csv`` and the signal layout to
        ``<stem>.signals.json``."""
        import csv  # here, not at the top: a run that writes no CSV never loads it

        path = Path(path)
        cols, header = [self.t[:, None]], ["time"]
        for n in self.signals:
            cols.append(self._flat(n))
            header += [f"{c} [{u}]" if u else c
                       for c, u in zip(self.columns(n), self.unit_list(n), strict=True)]
        for n in self.modes:
            mc, jc, m, j = self._mode_cols(n)
            cols += [m, j]
            header += mc + jc
        data = np.hstack(cols)
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows(data.tolist())
        jpath = path.with_name(path.stem + ".jumps.csv")
        with open(jpath, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["block", "t", "j", "edge", "source", "target", "guard", "instance"])
            for jp in self.jumps:
                w.writerow([jp.block, repr(jp.t), jp.j, jp.edge, jp.source, jp.target,
                            repr(jp.guard), "" if jp.instance is None else jp.instance])
        layout = {"format": _CSV_FORMAT, "columns": header,
                  "signals": {n: self.width(n) for n in self.signals},
                  **{k: v for k, v in self._header().items() if k not in ("signals", "jumps")}}
        path.with_name(path.stem + ".signals.json").write_text(
            json.dumps(layout, indent=1, default=_jsonable))
        return path

    @classmethod
    @_load_errors("CSV")
    def load_csv(cls, path: str | Path) -> Trace:
        """Load a trace saved by :meth:`save_csv`.

        Reads the layout from ``<stem>.signals.json``; a CSV of the older
        format (first column ``t``, components ``name[i]``, no mode names)
        loads without it.
        """
        import csv

        path = Path(path)
        with open(path, newline="") as fh:
            header = next(csv.reader(fh))
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        jumps = []
        jpath = path.with_name(path.stem + ".jumps.csv")
        if jpath.exists():
            with open(jpath, newline="") as fh:
                for row in csv.DictReader(fh):
                    inst = row.get("instance") or None
                    jumps.append(Jump(row["block"], float(row["t"]), int(row["j"]), row["edge"],
                                      row["source"], row["target"], float(row["guard"]),
                                      None if inst is None else int(inst)))
        if header[0] == "t":
            return cls._load_csv_v1(header, data, jumps)
        lpath = path.with_name(path.stem + ".signals.json")
        if not lpath.is_file():
            raise ParameterError(f"`path` {str(path)!r}: its layout file {lpath.name!r} is "
                                 f"missing; without it the columns cannot be grouped into "
                                 f"signals (read the CSV with pandas.read_csv instead).")
        lay = json.loads(lpath.read_text())
        if lay.get("format") != _CSV_FORMAT or lay.get("columns") != header:
            raise ParameterError(f"`path` {str(path)!r}: the header does not match "
                                 f"{lpath.name!r} (the CSV was edited or the files are from "
                                 f"different runs).")
        signals, k = {}, 1
        for n, w in lay["signals"].items():
            signals[n] = data[:, k:k + w]
            k += w
        modes, jcount = {}, {}
        widths = lay.get("mode_widths", {})
        for n in lay["modes"]:
            w = widths.get(n, 0)
            if w == 0:
                modes[n], jcount[n] = data[:, k].astype(int), data[:, k + 1].astype(int)
                k += 2
            else:  # a family's per-instance columns
                modes[n], jcount[n] = (data[:, k:k + w].astype(int),
                                       data[:, k + w:k + 2 * w].astype(int))
                k += 2 * w
        return cls(data[:, 0], signals, modes, jcount, lay["mode_names"], jumps, lay["meta"],
                   lay["labels"], lay["units"])

    @classmethod
    def _load_csv_v1(cls, header: list[str], data: np.ndarray, jumps: list[Jump]) -> Trace:
        signals: dict[str, list[int]] = {}
        modes, jcount = {}, {}
        for i, col in enumerate(header[1:], start=1):
            if col.endswith("]") and "[" in col:
                signals.setdefault(col[:col.rindex("[")], []).append(i)
            elif col.endswith(".mode"):
                modes[col[:-5]] = data[:, i].astype(int)
            elif col.endswith(".j"):
                jcount[col[:-2]] = data[:, i].astype(int)
        return cls(data[:, 0], {n: data[:, idx] for n, idx in signals.items()}, modes, jcount,
                   {}, jumps, {})

    # -- MATLAB -------------------------------------------------------------------------------
    def save_mat(self, path: str | Path) -> Path:
        """Save as a MATLAB ``.mat`` file (v5, :func:`scipy.io.savemat`).

        Variables: ``time`` (K x 1), one K x n matrix per signal and
        ``<automaton>_mode`` / ``<automaton>_j`` per automaton, each named by
        :func:`matlab_name` (``agent0.state`` becomes ``agent0_state``); and a
        struct ``hycosim_info`` whose fields, one per variable, hold the original
        name, the component labels and the units (cell arrays of char).
        """
        from scipy.io import savemat

        path = Path(path)
        out: dict[str, Any] = {"time": self.t[:, None]}
        info: dict[str, Any] = {}
        origin: dict[str, str] = {}

        def put(name: str, value: np.ndarray, labels: list[str], units: list[str]) -> None:
            var = matlab_name(name)
            if var in out or var == "hycosim_info":
                raise ParameterError(f"`save_mat`: {name!r} and {origin.get(var, var)!r} both "
                                     f"map to the MATLAB name {var!r}; rename one signal.")
            origin[var] = name
            out[var] = value
            info[var] = {"name": name, "labels": _cellstr(labels), "units": _cellstr(units)}

        for n in self.signals:
            put(n, self._flat(n), self.columns(n), self.unit_list(n))
        for n in self.modes:
            mc, jc, m, j = self._mode_cols(n)
            put(f"{n}.mode", m.astype(float), mc, [""] * len(mc))
            put(f"{n}.j", j.astype(float), jc, [""] * len(jc))
        out["hycosim_info"] = info
        savemat(path, out, long_field_names=True, do_compression=True)
        return path

    # -- pandas, xarray, parquet --------------------------------------------------------------
    def to_pandas(self):
        """A ``pandas.DataFrame`` indexed by ``time``, one column per component
        (named by :meth:`columns`), then ``<automaton>.mode`` and
        ``<automaton>.j``; ``df.attrs["hycosim"]`` keeps the layout so
        :meth:`from_pandas` rebuilds the trace (jumps included). Needs pandas."""
        pd = _optional("pandas", "pandas")
        data: dict[str, np.ndarray] = {}
        for n in self.signals:
            flat = self._flat(n)
            for i, c in enumerate(self.columns(n)):
                data[c] = flat[:, i]
        for n in self.modes:
            mc, jc, m, j = self._mode_cols(n)
            for i, c in enumerate(mc):
                data[c] = m[:, i]
            for i, c in enumerate(jc):
                data[c] = j[:, i]
        df = pd.DataFrame(data, index=pd.Index(self.t, name="time"))
        h = self._header()
        h["signals"] = {n: self.columns(n) for n in self.signals}
        df.attrs["hycosim"] = json.loads(json.dumps(h, default=_jsonable))
        return df

    @classmethod
    def from_pandas(cls, df) -> Trace:
        """Rebuild a trace from :meth:`to_pandas` output (``df.attrs["hycosim"]``)."""
        h = getattr(df, "attrs", {}).get("hycosim")
        if h is None:
            raise ParameterError("`df` has no attrs['hycosim'] layout; only a DataFrame made by "
                                 "Trace.to_pandas() (or read back with its attrs) can be turned "
                                 "into a Trace.")
        signals = {n: df[cols].to_numpy(dtype=float) for n, cols in h["signals"].items()}
        modes, jc = {}, {}
        for n in h["modes"]:
            w = h.get("mode_widths", {}).get(n, 0)
            mcols = [f"{n}.mode"] if w == 0 else [f"{n}.mode[{i}]" for i in range(w)]
            jcols = [f"{n}.j"] if w == 0 else [f"{n}.j[{i}]" for i in range(w)]
            m, j = df[mcols].to_numpy(dtype=int), df[jcols].to_numpy(dtype=int)
            modes[n], jc[n] = (m[:, 0], j[:, 0]) if w == 0 else (m, j)
        return cls(df.index.to_numpy(dtype=float), signals, modes, jc, h["mode_names"],
                   [Jump(**j) for j in h["jumps"]], h["meta"], h["labels"], h["units"])

    def to_xarray(self):
        """An ``xarray.Dataset`` on the coordinate ``time``: one variable per
        signal with dims ``("time", "<name>.component")`` whose coordinate holds
        the component names, ``attrs["units"]`` their units; one integer variable
        ``<automaton>.mode`` per automaton (``attrs["mode_names"]``). Needs xarray."""
        xr = _optional("xarray", "xarray")
        vars_: dict[str, Any] = {}
        for n in self.signals:
            dim = f"{n}.component"
            vars_[n] = xr.DataArray(self._flat(n), dims=("time", dim),
                                    coords={dim: self.columns(n)},
                                    attrs={"units": self.unit_list(n)})
        for n in self.modes:
            dims = ("time",) if self.modes[n].ndim == 1 else ("time", f"{n}.instance")
            vars_[f"{n}.mode"] = xr.DataArray(self.modes[n], dims=dims,
                                              attrs={"mode_names": self.mode_names.get(n, [])})
            vars_[f"{n}.j"] = xr.DataArray(self.jump_counts[n], dims=dims)
        return xr.Dataset(vars_, coords={"time": ("time", self.t, {"units": "s"})},
                          attrs={"meta": json.dumps(self.meta, default=_jsonable)})

    def save_parquet(self, path: str | Path) -> Path:
        """Save :meth:`to_pandas` as Parquet (needs pandas and pyarrow)."""
        _optional("pyarrow", "parquet")
        path = Path(path)
        self.to_pandas().to_parquet(path)
        return path

    def save(self, stem: str | Path, fmt: str) -> Path:
        """Save as ``<stem>.<fmt>`` with ``fmt`` one of :data:`FORMATS`."""
        if fmt not in FORMATS:
            raise ParameterError(f"`fmt` must be one of {', '.join(FORMATS)}; got {fmt!r}.")
        path = Path(f"{stem}.{fmt}")
        return getattr(self, f"save_{fmt}")(path)


_JUMP_FIELDS = tuple(f.name for f in fields(Jump))


def _jump_dict(jump: Jump) -> dict[str, Any]:
    """``dataclasses.asdict(jump)`` without its deep copies (every field is a scalar): a
    trace's header is written with one per jump."""
    return {f: getattr(jump, f) for f in _JUMP_FIELDS}


def matlab_name(name: str) -> str:
    """A valid MATLAB variable name for a signal name.

    Every character outside ``[A-Za-z0-9_]`` becomes ``_`` (so ``.`` and the
    brackets of ``x[3]`` do: ``agent0.state`` -> ``agent0_state``, ``x[3]`` ->
    ``x_3_``), a name that does not start with a letter gets the prefix ``x``,
    and the result is cut to MATLAB's 63 characters.

    Examples
    --------
    >>> matlab_name("agent0.state")
    'agent0_state'
    >>> matlab_name("3d.pos[0]")
    'x3d_pos_0_'
    """
    out = re.sub(r"[^A-Za-z0-9_]", "_", name)
    if not out or not out[0].isalpha():
        out = "x" + out
    return out[:63]


def _cellstr(items: list[str]) -> np.ndarray:
    arr = np.empty((len(items), 1), dtype=object)
    for i, s in enumerate(items):
        arr[i, 0] = s
    return arr


def _optional(module: str, extra: str):
    """Import an optional dependency or say how to install it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise HycosimError(f"this needs {module}, an optional dependency: "
                           f"pip install 'hycosim[{extra}]'") from None


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
