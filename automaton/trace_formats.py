"""The file formats of a :class:`~automaton.trace.Trace` (see that module's docstring):
``.npz`` (everything, exactly), ``.csv`` (with its jumps and signal-layout files),
``.mat``, pandas (wide or long), xarray and ``.parquet``. Each writer takes the trace,
each reader the class to build; :meth:`Trace.save <automaton.trace.Trace.save>`,
:meth:`Trace.load <automaton.trace.Trace.load>` and the trace's ``save_*``/``load_*``
methods call them."""

from __future__ import annotations

import functools
import json
import re
import zipfile
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .exceptions import HycosimError, ParameterError
from .jsonsafe import json_default as _jsonable
from .jump import Event, Jump

if TYPE_CHECKING:  # the trace is read and built here, never imported (it imports this)
    from .trace import Trace

__all__ = ["FORMATS", "from_pandas", "load_csv", "load_npz", "load_parquet", "matlab_name",
           "save_csv",
           "save_mat", "save_npz", "save_parquet", "to_pandas", "to_xarray"]

#: The file formats of :meth:`Trace.save <automaton.trace.Trace.save>`.
FORMATS = ("npz", "csv", "mat", "parquet")
_CSV_FORMAT = "hycosim-csv-2"


def _load_errors(kind: str):
    """Turn any failure to read a trace file (missing, truncated, another format) into one
    ParameterError that names the path."""
    def wrap(load):
        @functools.wraps(load)
        def checked(cls, path, *args):
            try:
                return load(cls, path, *args)
            except ParameterError:
                raise
            except (OSError, ValueError, KeyError, IndexError, EOFError, StopIteration,
                    zipfile.BadZipFile, zlib.error) as exc:
                raise ParameterError(f"`path` {str(path)!r} is not a readable hycosim {kind} "
                                     f"trace: {type(exc).__name__}: {exc}") from None
        return checked
    return wrap


# -- npz -----------------------------------------------------------------------------------------
def save_npz(trace: Trace, path: str | Path, compress: bool = False) -> Path:
    """Save as ``.npz``; returns the path written.

    Parameters
    ----------
    path : str or Path
        The file (``.npz`` is appended if missing).
    compress : bool
        Deflate the arrays (``np.savez_compressed``). Off by default: noisy
        float signals shrink by about a quarter only, for some twenty times
        the write time. :meth:`load_npz` reads both.

    A trace whose arrays stream from a file (:mod:`automaton.trace_stream`) is written
    uncompressed piece by piece, or, to the file it streams into, amended in place.
    """
    from .trace_stream import is_stored, save_stored_npz

    if is_stored(trace) and not compress:
        return save_stored_npz(trace, path)
    path = Path(path)
    arrays: dict[str, np.ndarray] = {"t": trace.t}
    arrays.update(trace.signals)
    for n, v in trace.signals.items():
        if v.dtype == object:  # String/Binary ports: numpy text, which loads unpickled
            # (bytes as numpy bytes_, which drop trailing NUL bytes)
            arrays[n] = np.array(v.tolist(), dtype=bytes if v.size and
                                 isinstance(v.flat[0], bytes) else str)
    for n, v in trace.modes.items():
        arrays[f"{n}.mode"] = v
    for n, v in trace.jump_counts.items():
        arrays[f"{n}.j"] = v
    arrays["__trace__"] = np.array(json.dumps(trace._header(), default=_jsonable))
    (np.savez_compressed if compress else np.savez)(path, **arrays)  # type: ignore[arg-type]
    return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

def load_npz(cls: type[Trace], path: str | Path, lazy: bool = False) -> Trace:
    """Load a trace saved by :meth:`save_npz`; with ``lazy``, an uncompressed file's
    signals, modes and jump counters stay in the file as
    :class:`~automaton.trace_stream.StoredArray` (read as they are indexed; the times are
    read whole), a compressed one loads whole."""
    if not isinstance(lazy, bool):
        raise ParameterError(f"`lazy` must be True or False; got {lazy!r}.")
    return _load_npz(cls, path, lazy)


@_load_errors(".npz")
def _load_npz(cls: type[Trace], path: str | Path, lazy: bool) -> Trace:
    from .trace_stream import NpzStore

    store = NpzStore.open(path) if lazy else None
    with np.load(path, allow_pickle=False) as z:
        if "__trace__" not in z:
            raise ParameterError(f"`path` {str(path)!r} is not a hycosim trace (no header).")
        h = json.loads(str(z["__trace__"]))

        def get(key: str):
            return z[key] if store is None else store.stored(key)

        return cls(z["t"], {n: get(n) for n in h["signals"]},
                   {n: get(f"{n}.mode") for n in h["modes"]},
                   {n: get(f"{n}.j") for n in h["modes"]},
                   h["mode_names"], [Jump(**j) for j in h["jumps"]], h["meta"],
                   h.get("labels", {}), h.get("units", {}), h.get("fleets", {}),
                   [Event.from_dict(e) for e in h.get("events", [])])

# -- csv -----------------------------------------------------------------------------------------
def save_csv(trace: Trace, path: str | Path) -> Path:
    """Save as CSV (see the module docstring): columns ``time``, one per signal
    component headed ``name [unit]``, ``name.mode`` and ``name.j`` per
    automaton; the jumps go to ``<stem>.jumps.csv`` and the signal layout to
    ``<stem>.signals.json``."""
    import csv  # here, not at the top: a run that writes no CSV never loads it

    path = Path(path)
    cols, header = [trace.t[:, None]], ["time"]
    for n in trace.signals:
        cols.append(trace._flat(n))
        header += [f"{c} [{u}]" if u else c
                   for c, u in zip(trace.columns(n), trace.unit_list(n), strict=True)]
    for n in trace.modes:
        mc, jc, m, j = trace._mode_cols(n)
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
        for jp in trace.jumps:
            w.writerow([jp.block, repr(jp.t), jp.j, jp.edge, jp.source, jp.target,
                        repr(jp.guard), "" if jp.instance is None else jp.instance])
    layout = {"format": _CSV_FORMAT, "columns": header,
              "signals": {n: trace.width(n) for n in trace.signals},
              "shapes": {n: list(v.shape[1:]) for n, v in trace.signals.items()},
              **{k: v for k, v in trace._header().items() if k not in ("signals", "jumps")}}
    path.with_name(path.stem + ".signals.json").write_text(
        json.dumps(layout, indent=1, default=_jsonable))
    return path

@_load_errors("CSV")
def load_csv(cls: type[Trace], path: str | Path) -> Trace:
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
        return _load_csv_v1(cls, header, data, jumps)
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
    shapes = lay.get("shapes", {})
    for n, w in lay["signals"].items():
        signals[n] = data[:, k:k + w]
        if n in shapes:
            signals[n] = signals[n].reshape(len(data), *shapes[n])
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
               lay["labels"], lay["units"], lay.get("fleets", {}))

def _load_csv_v1(cls: type[Trace], header: list[str], data: np.ndarray, jumps: list[Jump]) -> Trace:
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

# -- MATLAB --------------------------------------------------------------------------------------
def save_mat(trace: Trace, path: str | Path) -> Path:
    """Save as a MATLAB ``.mat`` file (v5, :func:`scipy.io.savemat`).

    Variables: ``time`` (K x 1), one K x n matrix per signal and
    ``<automaton>_mode`` / ``<automaton>_j`` per automaton, each named by
    :func:`matlab_name` (``agent0.state`` becomes ``agent0_state``); and a
    struct ``hycosim_info`` whose fields, one per variable, hold the original
    name, the component labels and the units (cell arrays of char). A fleet
    signal is one K x N x k array whose ``hycosim_info`` entry holds one
    instance's labels and units and, in ``instances``, the instances' names
    (``agent0`` ..): column ``c`` of instance ``i`` is ``instances{i}.labels{c}``.
    """
    from scipy.io import savemat

    path = Path(path)
    out: dict[str, Any] = {"time": trace.t[:, None]}
    info: dict[str, Any] = {}
    origin: dict[str, str] = {}

    def put(name: str, value: np.ndarray, labels: list[str], units: list[str],
            instances: list[str] | None = None) -> None:
        var = matlab_name(name)
        if var in out or var == "hycosim_info":
            raise ParameterError(f"`save_mat`: {name!r} and {origin.get(var, var)!r} both "
                                 f"map to the MATLAB name {var!r}; rename one signal.")
        origin[var] = name
        out[var] = value
        info[var] = {"name": name, "labels": _cellstr(labels), "units": _cellstr(units)}
        if instances is not None:
            info[var]["instances"] = _cellstr(instances)

    for n, v in trace.signals.items():
        if n in trace.fleets:
            put(n, v.reshape(len(trace.t), v.shape[1], -1), trace.instance_columns(n),
                list(trace.units.get(n) or [""] * trace._iwidth(n)), trace.instance_names(n))
        else:
            put(n, trace._flat(n), trace.columns(n), trace.unit_list(n))
    for n in trace.modes:
        mc, jc, m, j = trace._mode_cols(n)
        put(f"{n}.mode", m.astype(float), mc, [""] * len(mc))
        put(f"{n}.j", j.astype(float), jc, [""] * len(jc))
    out["hycosim_info"] = info
    savemat(path, out, long_field_names=True, do_compression=True)
    return path

# -- pandas, xarray, parquet --------------------------------------------------------------
def to_pandas(trace: Trace, layout: str = "wide"):
    """The trace as a ``pandas.DataFrame``; ``df.attrs["hycosim"]`` keeps the layout
    so :meth:`from_pandas` rebuilds the trace (jumps included). Needs pandas.

    Parameters
    ----------
    layout : {'wide', 'long'}
        ``wide``: indexed by ``time``, one column per component (named by
        :meth:`columns`, ``agent0.phi``), then ``<automaton>.mode`` and
        ``<automaton>.j``. ``long`` (a trace with fleet signals of one N):
        indexed by ``(time, instance)``, a column ``agent`` with the instance's
        name, one column per component of one instance (``phi``), the family
        modes per instance, and the other signals and automata repeated on
        every instance's row.
    """
    pd = _optional("pandas", "pandas")
    if layout == "long":
        return _to_pandas_long(trace, pd)
    if layout != "wide":
        raise ParameterError(f"`layout` must be 'wide' or 'long'; got {layout!r}.")
    data: dict[str, np.ndarray] = {}
    for n in trace.signals:
        flat = trace._flat(n)
        for i, c in enumerate(trace.columns(n)):
            data[c] = flat[:, i]
    for n in trace.modes:
        mc, jc, m, j = trace._mode_cols(n)
        for i, c in enumerate(mc):
            data[c] = m[:, i]
        for i, c in enumerate(jc):
            data[c] = j[:, i]
    df = pd.DataFrame(data, index=pd.Index(trace.t, name="time"))
    h = trace._header()
    h["signals"] = {n: trace.columns(n) for n in trace.signals}
    h.update(layout="wide", shapes={s: list(v.shape[1:]) for s, v in trace.signals.items()})
    df.attrs["hycosim"] = json.loads(json.dumps(h, default=_jsonable))
    return df

def _to_pandas_long(trace: Trace, pd):
    sizes = {trace.signals[s].shape[1] for s in trace.fleets}
    if len(sizes) != 1:
        raise ParameterError(f"`layout` 'long' needs fleet signals of one size N; got "
                             f"sizes {sorted(sizes)}.")
    (n,) = sizes
    K = len(trace.t)
    data: dict[str, Any] = {}
    names = trace.instance_names(next(iter(trace.fleets)))
    data["agent"] = pd.Categorical.from_codes(np.tile(np.arange(n), K), names)
    cols: dict[str, list[str]] = {}
    for s, v in trace.signals.items():
        if s in trace.fleets:
            cols[s] = trace.instance_columns(s)
            flat = v.reshape(K * n, -1)
        else:
            cols[s] = trace.columns(s)
            flat = np.repeat(trace._flat(s), n, axis=0)
        for i, c in enumerate(cols[s]):
            if c in data:
                raise ParameterError(f"`layout` 'long': the column {c!r} of signal {s!r} "
                                     f"is also another signal's; relabel one.")
            data[c] = flat[:, i]
    fam = {a for a, m in trace.modes.items() if m.ndim == 2 and m.shape[1] == n}
    for a in trace.modes:
        for c, v in ((f"{a}.mode", trace.modes[a]), (f"{a}.j", trace.jump_counts[a])):
            data[c] = v.reshape(-1) if a in fam else np.repeat(v.reshape(K, -1)[:, 0], n)
    index = pd.MultiIndex.from_arrays([np.repeat(trace.t, n), np.tile(np.arange(n), K)],
                                      names=["time", "instance"])
    df = pd.DataFrame(data, index=index)
    h = trace._header()
    h.update(signals=cols, layout="long", instances=n,
             shapes={s: list(v.shape[1:]) for s, v in trace.signals.items()},
             families=sorted(fam))
    df.attrs["hycosim"] = json.loads(json.dumps(h, default=_jsonable))
    return df

def from_pandas(cls: type[Trace], df) -> Trace:
    """Rebuild a trace from :meth:`to_pandas` output (``df.attrs["hycosim"]``)."""
    h = getattr(df, "attrs", {}).get("hycosim")
    if h is None:
        raise ParameterError("`df` has no attrs['hycosim'] layout; only a DataFrame made by "
                             "Trace.to_pandas() (or read back with its attrs) can be turned "
                             "into a Trace.")
    if h.get("layout") == "long":
        return _from_pandas_long(cls, df, h)
    signals = {n: df[cols].to_numpy(dtype=float) for n, cols in h["signals"].items()}
    for n, shape in h.get("shapes", {}).items():
        signals[n] = signals[n].reshape(len(df), *shape)
    modes, jc = {}, {}
    for n in h["modes"]:
        w = h.get("mode_widths", {}).get(n, 0)
        mcols = [f"{n}.mode"] if w == 0 else [f"{n}.mode[{i}]" for i in range(w)]
        jcols = [f"{n}.j"] if w == 0 else [f"{n}.j[{i}]" for i in range(w)]
        m, j = df[mcols].to_numpy(dtype=int), df[jcols].to_numpy(dtype=int)
        modes[n], jc[n] = (m[:, 0], j[:, 0]) if w == 0 else (m, j)
    return cls(df.index.to_numpy(dtype=float), signals, modes, jc, h["mode_names"],
               [Jump(**j) for j in h["jumps"]], h["meta"], h["labels"], h["units"],
               h.get("fleets", {}))

def _from_pandas_long(cls: type[Trace], df, h: dict) -> Trace:
    n = int(h["instances"])
    K = len(df) // n
    signals = {}
    for s, cols in h["signals"].items():
        v = df[cols].to_numpy(dtype=float)
        signals[s] = v.reshape(K, *h["shapes"][s]) if s in h["fleets"] else \
            v[::n].reshape(K, *h["shapes"][s])
    modes, jc = {}, {}
    for a in h["modes"]:
        m, j = df[f"{a}.mode"].to_numpy(dtype=int), df[f"{a}.j"].to_numpy(dtype=int)
        modes[a], jc[a] = (m.reshape(K, n), j.reshape(K, n)) if a in h["families"] else \
            (m[::n], j[::n])
    t = df.index.get_level_values("time").to_numpy(dtype=float)[::n]
    return cls(t, signals, modes, jc, h["mode_names"], [Jump(**j) for j in h["jumps"]],
               h["meta"], h["labels"], h["units"], h["fleets"])

def load_parquet(cls: type[Trace], path: str | Path) -> Trace:
    """Load a trace saved by :func:`save_parquet` (needs pandas and pyarrow)."""
    pd = _optional("pandas", "pandas")
    _optional("pyarrow", "parquet")
    return from_pandas(cls, pd.read_parquet(path))


def to_xarray(trace: Trace):
    """An ``xarray.Dataset`` on the coordinate ``time``: one variable per
    signal with dims ``("time", "<name>.component")`` whose coordinate holds
    the component names, ``attrs["units"]`` their units; one integer variable
    ``<automaton>.mode`` per automaton (``attrs["mode_names"]``). Needs xarray."""
    xr = _optional("xarray", "xarray")
    vars_: dict[str, Any] = {}
    for n, v in trace.signals.items():
        dim = f"{n}.component"
        if n in trace.fleets:  # (time, instance, component)
            inst = f"{n}.instance"
            vars_[n] = xr.DataArray(v.reshape(len(trace.t), v.shape[1], -1),
                                    dims=("time", inst, dim),
                                    coords={inst: trace.instance_names(n),
                                            dim: trace.instance_columns(n)},
                                    attrs={"units": list(trace.units.get(n) or
                                                         [""] * trace._iwidth(n))})
            continue
        vars_[n] = xr.DataArray(trace._flat(n), dims=("time", dim),
                                coords={dim: trace.columns(n)},
                                attrs={"units": trace.unit_list(n)})
    for n in trace.modes:
        dims = ("time",) if trace.modes[n].ndim == 1 else ("time", f"{n}.instance")
        vars_[f"{n}.mode"] = xr.DataArray(trace.modes[n], dims=dims,
                                          attrs={"mode_names": trace.mode_names.get(n, [])})
        vars_[f"{n}.j"] = xr.DataArray(trace.jump_counts[n], dims=dims)
    return xr.Dataset(vars_, coords={"time": ("time", trace.t, {"units": "s"})},
                      attrs={"meta": json.dumps(trace.meta, default=_jsonable)})

def save_parquet(trace: Trace, path: str | Path, layout: str | None = None) -> Path:
    """Save :meth:`to_pandas` as Parquet (needs pandas and pyarrow); ``layout``
    as there, default ``long`` for a trace with fleet signals (one column per
    component of one instance, not per instance) and ``wide`` otherwise. Read it
    back with ``Trace.from_pandas(pandas.read_parquet(path))``."""
    _optional("pyarrow", "parquet")
    path = Path(path)
    if layout is None:
        layout = "long" if trace.fleets else "wide"
    to_pandas(trace, layout).to_parquet(path)
    return path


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
