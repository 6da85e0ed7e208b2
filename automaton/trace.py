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

The formats' readers and writers are :mod:`automaton.trace_formats`.

``.npz``
    Everything, exactly (:meth:`Trace.save_npz`, uncompressed unless asked;
    :meth:`Trace.load_npz` reads either): one array per signal, a fleet
    signal as its (K, N, k) array. A run can write it in chunks as it goes
    (``Master(..., stream_to=path)``, :mod:`automaton.trace_stream`): its trace's
    arrays then stay in the file and are read as they are indexed
    (``Trace.load_npz(path, lazy=True)`` reads any uncompressed one so).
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

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import trace_formats as _formats
from .exceptions import ParameterError
from .jump import Event, Jump, event_dict, jump_dict
from .trace_formats import FORMATS, matlab_name
from .trace_formats import _optional as _optional  # noqa: F401 - the studies ask it here

__all__ = ["FORMATS", "Trace", "matlab_name"]  # and Jump, Event (automaton.jump), re-exported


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
    events : list of Event
        The instants at which blocks went through their event mode (FMI 3 co-simulation
        FMUs in Event Mode under a master with event location), each with every recorded
        signal just before and just after it; :meth:`superdense` puts them in the rows.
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
    events: list[Event] = field(default_factory=list)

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
        """The first ``k`` samples (used for the partial trace of a failed run), with the
        events up to the last one's time."""
        return Trace(self.t[:k].copy(), {n: v[:k].copy() for n, v in self.signals.items()},
                     {n: v[:k].copy() for n, v in self.modes.items()},
                     {n: v[:k].copy() for n, v in self.jump_counts.items()},
                     dict(self.mode_names), list(self.jumps), dict(self.meta),
                     dict(self.labels), dict(self.units), dict(self.fleets),
                     [e for e in self.events if k and e.t <= self.t[k - 1]])

    def superdense(self) -> Trace:
        """The trace on the superdense time domain: every :class:`Event`'s values before
        and after its instant as two rows at its time ``t`` (before the regular sample
        that follows it, which may have the same time), so a signal's jumps are in its
        rows: ``tr.superdense()["ball.v"]`` holds the velocity before and after each
        impact. Without events the trace itself."""
        if not self.events:
            return self
        order = sorted(self.events, key=lambda e: (e.sample, e.t))
        rows: list[tuple[float, dict | int]] = []
        at = 0
        for i in range(len(self.t) + 1):
            while at < len(order) and order[at].sample <= i:
                e = order[at]
                rows += [(e.t, e.pre), (e.t, e.post)]
                at += 1
            if i < len(self.t):
                rows.append((float(self.t[i]), i))

        def column(name: str, arr: np.ndarray) -> np.ndarray:
            out = np.empty((len(rows), *arr.shape[1:]), dtype=arr.dtype)
            for r, (_, src) in enumerate(rows):
                if isinstance(src, int):
                    out[r] = arr[src]
                else:
                    out[r] = src.get(name, np.full(arr.shape[1:], np.nan)
                                     if arr.dtype.kind == "f" else arr[0])
            return out

        t = np.array([r[0] for r in rows])
        tr = Trace(t, {n: column(n, v) for n, v in self.signals.items()},
                   {n: column(f"{n}.mode", v) for n, v in self.modes.items()},
                   {n: column(f"{n}.j", v) for n, v in self.jump_counts.items()},
                   dict(self.mode_names), list(self.jumps), dict(self.meta), dict(self.labels),
                   dict(self.units), dict(self.fleets))
        tr.meta["superdense"] = True
        return tr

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
                "mode_names": self.mode_names, "jumps": [jump_dict(j) for j in self.jumps],
                "events": [event_dict(e) for e in self.events],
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

    # -- formats (automaton.trace_formats) -----------------------------------------------------
    def save_npz(self, path: str | Path, compress: bool = False) -> Path:
        """Save as ``.npz`` (everything, exactly; uncompressed unless ``compress``);
        returns the path written (:func:`~automaton.trace_formats.save_npz`)."""
        return _formats.save_npz(self, path, compress)

    @classmethod
    def load_npz(cls, path: str | Path, lazy: bool = False) -> Trace:
        """Load a trace saved by :meth:`save_npz`; ``lazy``: its arrays read from the file
        as they are indexed (:func:`~automaton.trace_formats.load_npz`)."""
        return _formats.load_npz(cls, path, lazy)

    def save_csv(self, path: str | Path) -> Path:
        """Save as CSV with ``<stem>.jumps.csv`` and ``<stem>.signals.json``
        (:func:`~automaton.trace_formats.save_csv`)."""
        return _formats.save_csv(self, path)

    @classmethod
    def load_csv(cls, path: str | Path) -> Trace:
        """Load a trace saved by :meth:`save_csv`, or the older format
        (:func:`~automaton.trace_formats.load_csv`)."""
        return _formats.load_csv(cls, path)

    def save_mat(self, path: str | Path) -> Path:
        """Save as a MATLAB ``.mat`` file (:func:`~automaton.trace_formats.save_mat`)."""
        return _formats.save_mat(self, path)

    def to_pandas(self, layout: str = "wide"):
        """A pandas DataFrame, ``wide`` or ``long``
        (:func:`~automaton.trace_formats.to_pandas`)."""
        return _formats.to_pandas(self, layout)

    @classmethod
    def from_pandas(cls, df) -> Trace:
        """Rebuild a trace from :meth:`to_pandas` output
        (:func:`~automaton.trace_formats.from_pandas`)."""
        return _formats.from_pandas(cls, df)

    def to_xarray(self):
        """An xarray Dataset (:func:`~automaton.trace_formats.to_xarray`)."""
        return _formats.to_xarray(self)

    def save_parquet(self, path: str | Path, layout: str | None = None) -> Path:
        """Save :meth:`to_pandas` as Parquet
        (:func:`~automaton.trace_formats.save_parquet`)."""
        return _formats.save_parquet(self, path, layout)

    def save(self, stem: str | Path, fmt: str) -> Path:
        """Save as ``<stem>.<fmt>`` with ``fmt`` one of :data:`FORMATS`."""
        if fmt not in FORMATS:
            raise ParameterError(f"`fmt` must be one of {', '.join(FORMATS)}; got {fmt!r}.")
        path = Path(f"{stem}.{fmt}")
        return getattr(self, f"save_{fmt}")(path)

    @classmethod
    def load(cls, path: str | Path) -> Trace:
        """Load a trace written by :meth:`save`, by its suffix: ``.npz``, ``.csv`` or
        ``.parquet`` (the ``.mat`` file is for MATLAB and is not read back)."""
        suffix = Path(path).suffix.lower()
        if suffix == ".npz":
            return cls.load_npz(path)
        if suffix == ".csv":
            return cls.load_csv(path)
        if suffix == ".parquet":
            return _formats.load_parquet(cls, path)
        raise ParameterError(f"`path` must end in .npz, .csv or .parquet; got {str(path)!r}.")
