"""Traces on the hybrid time domain.

A :class:`Trace` holds the communication times ``t`` (K,), every recorded
signal (K, n), for each hybrid automaton its mode index and jump counter ``j``
at each time (so a sample is a point ``(t, j, mode)`` of the hybrid time
domain), and the list of jumps with the edge taken and the distance past its
threshold. Each signal may carry names and units for its components
(:meth:`Trace.set_labels`).

Formats
-------
A *fleet* signal (:meth:`Trace.set_fleet`) holds N instances at once, shape
(K, N, k): it is stored as that one array in memory and in every binary format,
and its per-instance names are labels: ``trace["agent3.state"]`` is a view of
row 3 of the fleet signal ``state``, its component ``phi`` is the column
``agent3.phi``, and :meth:`Trace.agent` gives one instance's trace.

``.npz``
    Everything, exactly (:meth:`Trace.save_npz`, uncompressed unless asked;
    :meth:`Trace.load_npz` reads either): one array per signal, a fleet
    signal as its (K, N, k) array.
``.csv``
    A ``time`` column, then one column per component, headed by its name and
    unit (``agent0.phi [rad]``), then ``<automaton>.mode`` and
    ``<automaton>.j``; the jumps go to ``<stem>.jumps.csv`` and the grouping of
    columns into signals to ``<stem>.signals.json``, so
    :meth:`Trace.load_csv` rebuilds the trace (it also reads the older format
    whose first column is ``t``).
    A fleet signal's columns are its instances' columns, instance by instance
    (``agent0.x .. agent0.dpsi, agent1.x ..``), the same as one signal per agent.
``.mat``
    :meth:`Trace.save_mat`, MATLAB names by :func:`matlab_name`; a fleet
    signal is one K x N x k array.
``pandas`` / ``xarray`` / ``.parquet``
    :meth:`Trace.to_pandas` (and back, :meth:`Trace.from_pandas`): ``wide``,
    one column per component, or ``long``, one row per time and instance;
    :meth:`Trace.to_xarray`; :meth:`Trace.save_parquet` (long when the trace
    has fleet signals); these need the optional extras ``hycosim[pandas]``,
    ``hycosim[xarray]``, ``hycosim[parquet]``.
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
    """One discrete transition of a hybrid automaton.

    ``guard`` is the signed distance past the edge's threshold when it was taken,
    ``phi = direction * g - hysteresis`` with ``g`` the guard value before the reset:
    positive for a jump on a guard (an edge fires only where ``phi > 0``; a located
    event's ``phi`` is small, the event being put just on its right side), ``0.0`` for a
    timed edge. A :class:`~automaton.hybrid.HybridAutomaton` and each instance of a
    :class:`~automaton.family.HybridFamily` record the same value
    (:meth:`automaton.firing.Firing.record`). Traces written before this convention hold
    ``direction * g`` (single automata) or ``g`` (families) here.
    """

    block: str      #: the automaton's block name
    t: float        #: time of the jump
    j: int          #: jump counter after the jump
    edge: str       #: edge name
    source: str     #: mode left
    target: str     #: mode entered
    guard: float    #: ``direction * g - hysteresis`` at the jump (0.0: a timed edge)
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
        Per signal, the unit of each component (``""``: none given). For a
        fleet signal, of each component of one instance.
    fleets : dict of str to str
        The fleet signals (shape (K, N, ...)) and the name pattern of their
        instances, ``"agent{i}"``: see :meth:`set_fleet`.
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
    fleets: dict[str, str] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        """Signal ``name``, or the view ``<instance>.<fleet signal>`` (``agent3.state``:
        row 3 of the fleet signal ``state``, shape (K, k), no copy)."""
        try:
            return self.signals[name]
        except KeyError:
            pass
        view = self._view(name)
        if view is None:
            from .exceptions import did_you_mean
            raise KeyError(f"no signal {name!r} in the trace{did_you_mean(name, self.signals)}") \
                from None
        return view

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and (name in self.signals or self._view(name) is not None)

    def _view(self, name: str) -> np.ndarray | None:
        for sig, pattern in self.fleets.items():
            head, _, tail = pattern.partition("{i}")
            tail = f"{tail}.{sig}"
            if len(name) > len(head) + len(tail) and name.startswith(head) and \
                    name.endswith(tail):
                mid = name[len(head):len(name) - len(tail)]
                v = self.signals[sig]
                if mid.isdigit() and str(int(mid)) == mid and int(mid) < v.shape[1]:
                    return v[:, int(mid)]
        return None

    def __len__(self) -> int:
        return len(self.t)

    def keys(self) -> list[str]:
        """The recorded signals' names (a fleet signal once; its instances' views are
        ``trace["agent3.state"]``)."""
        return list(self.signals)

    def __repr__(self) -> str:
        span = f"t = {self.t[0]:.6g} .. {self.t[-1]:.6g} s" if len(self.t) else "empty"
        sig = [f"{n} {tuple(v.shape[1:])}" + (f" x {self.fleets[n]}" if n in self.fleets else "")
               for n, v in self.signals.items()]
        more = f", ... ({len(sig)} in all)" if len(sig) > 8 else ""
        autos = f"; automata {', '.join(self.modes)}" if self.modes else ""
        return (f"<Trace: {len(self.t)} samples, {span}; signals {', '.join(sig[:8])}{more}"
                f"{autos}; {len(self.jumps)} jumps>")

    def truncated(self, k: int) -> Trace:
        """The first ``k`` samples (used for the partial trace of a failed run)."""
        return Trace(self.t[:k].copy(), {n: v[:k].copy() for n, v in self.signals.items()},
                     {n: v[:k].copy() for n, v in self.modes.items()},
                     {n: v[:k].copy() for n, v in self.jump_counts.items()},
                     dict(self.mode_names), list(self.jumps), dict(self.meta),
                     dict(self.labels), dict(self.units), dict(self.fleets))

    # -- fleets -------------------------------------------------------------------------------
    def set_fleet(self, name: str, pattern: str = "agent{i}", labels=None, units=None) -> None:
        """Declare signal ``name`` (K, N, ...) a fleet of N instances named by ``pattern``.

        Its instance ``i`` is then ``trace[pattern.format(i=i) + "." + name]``, its
        components' columns ``<instance>.<label>`` (``agent0.phi``), and ``labels``
        and ``units`` (as :meth:`set_labels`) name the components of *one* instance:
        nothing is built per instance until a format needs it.
        """
        v = self[name] if name in self.signals else None
        if v is None or v.ndim < 2:
            raise ParameterError(f"`name` must be a recorded signal of shape (K, N, ...) to be "
                                 f"a fleet; got {name!r}"
                                 f"{'' if v is None else f' of shape {v.shape}'}.")
        if not isinstance(pattern, str) or pattern.count("{i}") != 1 or \
                any(c in pattern.replace("{i}", "") for c in "[]{},\n"):
            raise ParameterError(f"`pattern` must hold '{{i}}' once and none of '[]{{}},'; got "
                                 f"{pattern!r}.")
        old = (self.fleets.get(name), self.labels.pop(name, None), self.units.pop(name, None))
        self.fleets[name] = pattern
        try:
            self.set_labels_many({name: (labels, units)})
        except ParameterError:
            if old[0] is None:
                del self.fleets[name]
            else:
                self.fleets[name] = old[0]
            for d, v0 in ((self.labels, old[1]), (self.units, old[2])):
                if v0 is not None:
                    d[name] = v0
            raise

    def instance_names(self, name: str) -> list[str]:
        """The instances' names of fleet signal ``name`` (``agent0 .. agentN-1``)."""
        pattern = self.fleets[name]
        return [pattern.format(i=i) for i in range(self.signals[name].shape[1])]

    def _iwidth(self, name: str) -> int:
        """Components of one instance of a fleet signal (of the whole signal otherwise)."""
        v = self[name]
        if name in self.fleets:
            return int(np.prod(v.shape[2:]))
        return self.width(name)

    def agent(self, i: int) -> Trace:
        """Instance ``i`` of every fleet signal as a trace of its own (views, no copy):
        ``trace.agent(3)["state"]`` is ``trace["agent3.state"]``; the other signals,
        the single automata, the family modes of instance ``i`` and its jumps come
        along."""
        if not self.fleets:
            raise ParameterError("`agent` needs a trace with fleet signals; this one has none "
                                 "(see Trace.set_fleet).")
        n = min(self.signals[s].shape[1] for s in self.fleets)
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < n:
            raise ParameterError(f"`i` must be an instance index in [0, {n - 1}]; got {i!r}.")
        sig = {s: (v[:, i] if s in self.fleets else v) for s, v in self.signals.items()}
        fam = {a for a, m in self.modes.items() if m.ndim == 2}
        return Trace(self.t, sig, {a: m[:, i] if a in fam else m for a, m in self.modes.items()},
                     {a: j[:, i] if a in fam else j for a, j in self.jump_counts.items()},
                     dict(self.mode_names),
                     [jp for jp in self.jumps if jp.instance is None or jp.instance == i],
                     {**self.meta, "instance": int(i)},
                     {s: list(v) for s, v in self.labels.items()},
                     {s: list(v) for s, v in self.units.items()})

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
        # A fleet signal's labels name one instance's components; they clash only with the
        # labels of fleets of the same pattern (their columns are <instance>.<label>).
        def key(sig: str, c: str):
            return c if sig not in self.fleets else (self.fleets[sig], c)

        owner = {key(s, c): s for s, lab in self.labels.items() for c in lab}
        new_labels: dict[str, list[str]] = {}
        new_units: dict[str, list[str]] = {}
        for name, (labels, units) in spec.items():
            n = self._iwidth(name)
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
                clash = sorted({c for c in labels if owner.get(key(name, c), name) != name})
                if clash:
                    raise ParameterError(f"`labels` for signal {name!r}: {clash} already name "
                                         f"components of other signals.")
                for c in self.labels.get(name, ()):
                    del owner[key(name, c)]
                owner.update(dict.fromkeys((key(name, c) for c in labels), name))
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
        """Column names of the components of signal ``name`` (of a fleet signal: every
        instance's, instance by instance, ``agent0.x .. agent1.x ..``)."""
        if name in self.fleets:
            comp = self.instance_columns(name)
            return [f"{a}.{c}" for a in self.instance_names(name) for c in comp]
        lab = self.labels.get(name)
        return list(lab) if lab is not None else [f"{name}[{i}]" for i in range(self.width(name))]

    def instance_columns(self, name: str) -> list[str]:
        """The component labels of one instance of fleet signal ``name`` (default
        ``name[i]``, or ``name`` for a (K, N) signal)."""
        lab = self.labels.get(name)
        if lab is not None:
            return list(lab)
        return [name] if self.signals[name].ndim == 2 else \
            [f"{name}[{i}]" for i in range(self._iwidth(name))]

    def unit_list(self, name: str) -> list[str]:
        """Units of the components of signal ``name`` (``""`` when none is given)."""
        u = list(self.units.get(name) or [""] * self._iwidth(name))
        return u * self.signals[name].shape[1] if name in self.fleets else u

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
                "meta": self.meta, "labels": self.labels, "units": self.units,
                "fleets": self.fleets}

    def plot(self, *names: str, agents=(0,), max_lines: int = 12):
        """A quick look: each signal of ``names`` (default the first four) against time
        on a panel of its own, a fleet signal for the instances ``agents``, at most
        ``max_lines`` lines per panel. Returns the matplotlib figure (close it when
        done)."""
        import matplotlib.pyplot as plt

        names = names or tuple(self.signals)[:4]
        if not names:
            raise ParameterError("`names`: the trace has no signal to plot.")
        fig, axs = plt.subplots(len(names), 1, sharex=True, squeeze=False,
                                figsize=(7, 1.0 + 1.8 * len(names)))
        for ax, name in zip(axs[:, 0], names, strict=True):
            v = self[name]
            if name in self.fleets:
                cols = self.instance_columns(name)
                lines = [(v[:, i].reshape(len(self.t), -1)[:, c], f"{self.fleets[name]}.{lab}"
                          .replace("{i}", str(i))) for i in agents for c, lab in enumerate(cols)]
            else:
                lines = list(zip(self._flat(name).T, self.columns(name), strict=True))
            for y, lab in lines[:max_lines]:
                ax.plot(self.t, y, lw=1, label=lab)
            units = sorted(set(self.units.get(name, ())) - {""})
            ax.set_ylabel(f"{name}" + (f" [{', '.join(units)}]" if units else ""), fontsize=8)
            ax.legend(fontsize=6, ncol=min(4, max(1, len(lines[:max_lines]))), loc="best")
        axs[-1, 0].set_xlabel("time [s]")
        fig.tight_layout()
        return fig

    def _repr_html_(self) -> str:
        """Jupyter's view: a small plot of the first signals and the table of every
        signal (see :func:`~automaton.display.trace_html`)."""
        from .display import trace_html

        return trace_html(self)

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
                       h.get("labels", {}), h.get("units", {}), h.get("fleets", {}))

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
                  "shapes": {n: list(v.shape[1:]) for n, v in self.signals.items()},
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
        name, the component labels and the units (cell arrays of char). A fleet
        signal is one K x N x k array whose ``hycosim_info`` entry holds one
        instance's labels and units and, in ``instances``, the instances' names
        (``agent0`` ..): column ``c`` of instance ``i`` is ``instances{i}.labels{c}``.
        """
        from scipy.io import savemat

        path = Path(path)
        out: dict[str, Any] = {"time": self.t[:, None]}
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

        for n, v in self.signals.items():
            if n in self.fleets:
                put(n, v.reshape(len(self.t), v.shape[1], -1), self.instance_columns(n),
                    list(self.units.get(n) or [""] * self._iwidth(n)), self.instance_names(n))
            else:
                put(n, self._flat(n), self.columns(n), self.unit_list(n))
        for n in self.modes:
            mc, jc, m, j = self._mode_cols(n)
            put(f"{n}.mode", m.astype(float), mc, [""] * len(mc))
            put(f"{n}.j", j.astype(float), jc, [""] * len(jc))
        out["hycosim_info"] = info
        savemat(path, out, long_field_names=True, do_compression=True)
        return path

    # -- pandas, xarray, parquet --------------------------------------------------------------
    def to_pandas(self, layout: str = "wide"):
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
            return self._to_pandas_long(pd)
        if layout != "wide":
            raise ParameterError(f"`layout` must be 'wide' or 'long'; got {layout!r}.")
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
        h.update(layout="wide", shapes={s: list(v.shape[1:]) for s, v in self.signals.items()})
        df.attrs["hycosim"] = json.loads(json.dumps(h, default=_jsonable))
        return df

    def _to_pandas_long(self, pd):
        sizes = {self.signals[s].shape[1] for s in self.fleets}
        if len(sizes) != 1:
            raise ParameterError(f"`layout` 'long' needs fleet signals of one size N; got "
                                 f"sizes {sorted(sizes)}.")
        (n,) = sizes
        K = len(self.t)
        data: dict[str, Any] = {}
        names = self.instance_names(next(iter(self.fleets)))
        data["agent"] = pd.Categorical.from_codes(np.tile(np.arange(n), K), names)
        cols: dict[str, list[str]] = {}
        for s, v in self.signals.items():
            if s in self.fleets:
                cols[s] = self.instance_columns(s)
                flat = v.reshape(K * n, -1)
            else:
                cols[s] = self.columns(s)
                flat = np.repeat(self._flat(s), n, axis=0)
            for i, c in enumerate(cols[s]):
                if c in data:
                    raise ParameterError(f"`layout` 'long': the column {c!r} of signal {s!r} "
                                         f"is also another signal's; relabel one.")
                data[c] = flat[:, i]
        fam = {a for a, m in self.modes.items() if m.ndim == 2 and m.shape[1] == n}
        for a in self.modes:
            for c, v in ((f"{a}.mode", self.modes[a]), (f"{a}.j", self.jump_counts[a])):
                data[c] = v.reshape(-1) if a in fam else np.repeat(v.reshape(K, -1)[:, 0], n)
        index = pd.MultiIndex.from_arrays([np.repeat(self.t, n), np.tile(np.arange(n), K)],
                                          names=["time", "instance"])
        df = pd.DataFrame(data, index=index)
        h = self._header()
        h.update(signals=cols, layout="long", instances=n,
                 shapes={s: list(v.shape[1:]) for s, v in self.signals.items()},
                 families=sorted(fam))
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
        if h.get("layout") == "long":
            return cls._from_pandas_long(df, h)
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

    @classmethod
    def _from_pandas_long(cls, df, h: dict) -> Trace:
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

    def to_xarray(self):
        """An ``xarray.Dataset`` on the coordinate ``time``: one variable per
        signal with dims ``("time", "<name>.component")`` whose coordinate holds
        the component names, ``attrs["units"]`` their units; one integer variable
        ``<automaton>.mode`` per automaton (``attrs["mode_names"]``). Needs xarray."""
        xr = _optional("xarray", "xarray")
        vars_: dict[str, Any] = {}
        for n, v in self.signals.items():
            dim = f"{n}.component"
            if n in self.fleets:  # (time, instance, component)
                inst = f"{n}.instance"
                vars_[n] = xr.DataArray(v.reshape(len(self.t), v.shape[1], -1),
                                        dims=("time", inst, dim),
                                        coords={inst: self.instance_names(n),
                                                dim: self.instance_columns(n)},
                                        attrs={"units": list(self.units.get(n) or
                                                             [""] * self._iwidth(n))})
                continue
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

    def save_parquet(self, path: str | Path, layout: str | None = None) -> Path:
        """Save :meth:`to_pandas` as Parquet (needs pandas and pyarrow); ``layout``
        as there, default ``long`` for a trace with fleet signals (one column per
        component of one instance, not per instance) and ``wide`` otherwise. Read it
        back with ``Trace.from_pandas(pandas.read_parquet(path))``."""
        _optional("pyarrow", "parquet")
        path = Path(path)
        if layout is None:
            layout = "long" if self.fleets else "wide"
        self.to_pandas(layout).to_parquet(path)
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
