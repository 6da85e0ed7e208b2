"""Generic blocks: sources, gain, sum, zero-order hold, unit delay, LTI state
space, python-control nonlinear systems, an ODE block with RK4 sub-steps, a
recorder, and the signal-routing and conditioning blocks a Simulink user
expects: Mux, Demux, Selector, Saturation, RateTransition and band-limited
white noise.

A block may name the components of its ports in ``port_labels`` (port -> one
name per component); the master records them as the trace's labels
(``block.name`` instead of ``block.port[i]``). :class:`StateSpace` and
:class:`NonlinearIOBlock` take them from a python-control system's signal names."""

from __future__ import annotations

import re
from typing import Callable, Mapping, Sequence

import numpy as np

from .block import Block, port_shape
from .exceptions import ParameterError, ShapeError
from .integrate import rk4
from .validate import as_array, positive_float, positive_int

__all__ = ["Constant", "Step", "Table", "Gain", "Affine", "Sum", "ZeroOrderHold", "UnitDelay",
           "StateSpace", "NonlinearIOBlock", "ODEBlock", "Recorder", "Mux", "Demux", "Selector",
           "Saturation", "RateTransition", "BandLimitedWhiteNoise"]

_DEFAULT_SIGNAL = re.compile(r"^[uyx]\[\d+\]$")


def _signal_labels(sys) -> dict[str, list[str]]:
    """A python-control system's input and output names as port labels (none for the
    default ``u[i]`` / ``y[i]`` names, which say no more than ``in[i]`` / ``out[i]``)."""
    out = {}
    for port, names in (("in", list(getattr(sys, "input_labels", []))),
                        ("out", list(getattr(sys, "output_labels", [])))):
        if names and not all(_DEFAULT_SIGNAL.match(str(n)) for n in names):
            out[port] = [str(n) for n in names]
    return out


class _VectorState:
    """Mixin for blocks whose whole state is the vector ``x`` (reset to ``x0``):
    initialisation and rollback."""

    x: np.ndarray
    x0: np.ndarray

    def initialize(self, t0: float) -> None:
        self.x = self.x0.copy()

    def get_state(self):
        return self.x.copy()

    def set_state(self, state) -> None:
        self.x = np.array(state, dtype=float)


class Constant(Block):
    """Output ``out`` = a constant vector."""

    stateless = True

    def __init__(self, name: str, value):
        v = np.atleast_1d(as_array("value", value))
        if v.ndim != 1:
            raise ShapeError(f"`value` must be a scalar or 1-D; got shape {v.shape}.")
        super().__init__(name, outputs={"out": v.size})
        self.y["out"] = v


class Step(Block):
    """Output ``before`` until ``t_step``, ``after`` from then on."""

    stateless = True

    def __init__(self, name: str, t_step: float, after, before=0.0):
        a = np.atleast_1d(as_array("after", after))
        b = np.broadcast_to(np.atleast_1d(as_array("before", before)), a.shape).copy()
        super().__init__(name, outputs={"out": a.size})
        self.t_step, self._a, self._b = float(t_step), a, b

    def output(self, t: float) -> None:
        # A tiny tolerance so t0 + k*h lands on the step time despite rounding.
        self.y["out"] = self._a if t >= self.t_step - 1e-12 else self._b


class Table(Block):
    """Output from a time table, as users write them (Modelica's CombiTimeTable).

    Parameters
    ----------
    name : str
    times : 1-D array
        Non-decreasing; a time written twice is a step: the first row is the value up to
        it (the left limit), the second from it on (at the time itself the output is the
        second). A time written three times is refused.
    values : array of shape (len(times),) or (len(times), n)
    kind : {'linear', 'hold'}
        Linear interpolation between rows, or the last row at or before ``t`` (``'zoh'``
        is the same as ``'hold'``).
    extrapolation : {'hold', 'periodic', 'error'}
        Outside ``[times[0], times[-1]]``: the first or last row; the table repeated with
        period ``times[-1] - times[0]`` (a step at the period's boundary when the first
        and last rows differ); or a :class:`SimulationError` naming the time and range.
    names : sequence of str, optional
        One name per column: each column is then also a scalar output port of its name
        (``"setpoint.w"``) and the vector port ``out`` is labelled with them.

    Notes
    -----
    :meth:`from_csv` reads a table from a CSV file by its header's column names. The
    output at a time ``t`` on a step that rounding puts a few ulps early (``t0 + k*h``)
    is the step's right value (a tolerance of 1e-12 relative to ``max(1, |t|)``).
    """

    stateless = True
    _KINDS = ("linear", "hold", "zoh")
    _EXTRAPOLATIONS = ("hold", "periodic", "error")

    def __init__(self, name: str, times, values, kind: str = "linear", *,
                 extrapolation: str = "hold", names: Sequence[str] | None = None):
        tt = as_array("times", times, (None,))
        vv = as_array("values", values)
        if vv.ndim == 1:
            vv = vv[:, None]
        if vv.ndim != 2 or vv.shape[0] != tt.size:
            raise ShapeError(f"`values` must have shape ({tt.size}, n) to match `times`; "
                             f"got {np.shape(values)}.")
        if tt.size < 1 or not np.all(np.isfinite(tt)) or np.any(np.diff(tt) < 0):
            raise ParameterError("`times` must be finite, non-decreasing and non-empty; "
                                 f"got {tt.tolist()}.")
        dup = np.flatnonzero((np.diff(tt[:-1]) == 0) & (np.diff(tt[1:]) == 0)) \
            if tt.size > 2 else np.array([], dtype=int)
        if dup.size:
            raise ParameterError(f"`times`: {float(tt[dup[0]])!r} appears more than twice; a step "
                                 f"is one time written twice (the values before and after).")
        if kind not in self._KINDS:
            raise ParameterError(f"`kind` must be 'linear' or 'hold'; got {kind!r}.")
        if extrapolation not in self._EXTRAPOLATIONS:
            raise ParameterError(f"`extrapolation` must be one of {self._EXTRAPOLATIONS}; got "
                                 f"{extrapolation!r}.")
        if extrapolation == "periodic" and not tt[-1] > tt[0]:
            raise ParameterError("`extrapolation` = 'periodic' needs a table that spans a "
                                 f"time; got times {tt.tolist()}.")
        cols = vv.shape[1]
        outs: dict[str, int] = {"out": cols}
        if names is not None:
            names = [str(n) for n in names]
            if len(names) != cols or len(set(names)) != cols or "out" in names or \
                    not all(names):
                raise ParameterError(f"`names` must be {cols} distinct non-empty names other "
                                     f"than 'out', one per column; got {names!r}.")
            outs.update(dict.fromkeys(names, 1))
            self.port_labels = {"out": list(names)}
        super().__init__(name, outputs=outs)
        self.times, self.values = tt, vv
        self.kind = "hold" if kind == "zoh" else kind
        self.extrapolation = extrapolation
        self.names = names
        self.source: str | None = None  #: the CSV file it was read from, if any

    @classmethod
    def from_csv(cls, name: str, path, columns: Sequence[str] | None = None, *,
                 time: str | None = None, kind: str = "linear", extrapolation: str = "hold",
                 delimiter: str | None = None) -> Table:
        """A table from a CSV file with a header row: the ``time`` column (default the
        first) and the ``columns`` named (default every other one), in that order.
        Lines starting with ``#`` are comments; the delimiter is sniffed (``,``, ``;``,
        tab) unless given. Read with pandas when it is installed, else with the
        standard library's :mod:`csv`; both give the same floats."""
        from pathlib import Path

        path = Path(path)
        if not path.is_file():
            raise ParameterError(f"`path`: the table {str(path)!r} does not exist.")
        header, rows = _read_csv(path, delimiter)
        where = f"the table {path.name!r}"
        tcol = header[0] if time is None else time
        want = [h for h in header if h != tcol] if columns is None else list(columns)
        for c in [tcol, *want]:
            if c not in header:
                raise ParameterError(f"`columns`: {where} has no column {c!r}; its header "
                                     f"is {header}.")
        if not want:
            raise ParameterError(f"`columns`: {where} has no value column besides {tcol!r}.")
        ix = [header.index(c) for c in [tcol, *want]]
        data = rows[:, ix]
        t = cls(name, data[:, 0], data[:, 1:], kind, extrapolation=extrapolation, names=want)
        t.source = str(path)
        return t

    def _row(self, t: float) -> np.ndarray:
        tt, vv = self.times, self.values
        t0, t1 = tt[0], tt[-1]
        if t < t0 or t > t1:
            if self.extrapolation == "error":
                from .exceptions import SimulationError

                raise SimulationError(f"table {self.name!r} has no value at t = {t:.9g} s: "
                                      f"its times span {t0:.9g} .. {t1:.9g} s and "
                                      f"extrapolation is 'error'.", t=t, block=self.name)
            if self.extrapolation == "periodic":
                period = t1 - t0
                t = t0 + (t - t0) % period
                if t >= t1 - 1e-12 * max(1.0, abs(t1)):
                    t = t0
        tol = 1e-12 * max(1.0, abs(t))
        # the last row at or before t (a step's second row at its time)
        j = int(np.searchsorted(tt, t + tol, side="right")) - 1
        if j < 0:
            return vv[0]
        if self.kind == "hold" or j >= tt.size - 1:
            return vv[j]
        w = min(max((t - tt[j]) / (tt[j + 1] - tt[j]), 0.0), 1.0)
        return vv[j] + w * (vv[j + 1] - vv[j])

    def output(self, t: float) -> None:
        row = np.array(self._row(t), dtype=float)
        self.y["out"] = row
        if self.names is not None:
            for k, n in enumerate(self.names):
                self.y[n] = row[k:k + 1]

    def csv_text(self) -> str:
        """The table as CSV text: a header ``time,<names>`` (``out[k]`` without names)
        and one row per time, every float exact (``repr``)."""
        names = self.names or [f"out[{k}]" for k in range(self.values.shape[1])]
        lines = [",".join(["time", *names])]
        lines += [",".join([repr(float(t)), *(repr(float(x)) for x in row)])
                  for t, row in zip(self.times, self.values, strict=True)]
        return "\n".join(lines) + "\n"

    def write_csv(self, path) -> None:
        """Write :meth:`csv_text` to ``path``."""
        from pathlib import Path

        Path(path).write_text(self.csv_text())


def _read_csv(path, delimiter: str | None) -> tuple[list[str], np.ndarray]:
    """``(header, rows)`` of a numeric CSV file (see :meth:`Table.from_csv`)."""
    import csv

    text = path.read_text()
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) < 2:
        raise ParameterError(f"`path`: the table {path.name!r} needs a header row and at "
                             f"least one row of values.")
    if delimiter is None:
        try:
            delimiter = csv.Sniffer().sniff(lines[0], delimiters=",;\t").delimiter
        except csv.Error:
            delimiter = ","
    try:
        import pandas as pd
    except ImportError:
        pd = None
    if pd is not None:
        from io import StringIO

        frame = pd.read_csv(StringIO("\n".join(lines)), sep=delimiter, skipinitialspace=True,
                            dtype=str)
        header = [str(h).strip() for h in frame.columns]
        cells = frame.to_numpy().tolist()
    else:
        reader = list(csv.reader(lines, delimiter=delimiter, skipinitialspace=True))
        header, cells = [h.strip() for h in reader[0]], reader[1:]
    rows = []
    for k, r in enumerate(cells, start=2):
        if len(r) != len(header):
            raise ParameterError(f"`path`: row {k} of the table {path.name!r} has {len(r)} "
                                 f"cells; its header has {len(header)}.")
        try:
            rows.append([float(str(x).strip()) for x in r])
        except ValueError:
            raise ParameterError(f"`path`: row {k} of the table {path.name!r} holds a cell "
                                 f"that is not a number: {r!r}.") from None
    return header, np.array(rows, dtype=float)


class Gain(Block):
    """``out = K @ in`` (K a scalar or a matrix)."""

    stateless = True

    def __init__(self, name: str, K, size: int | None = None):
        K = as_array("K", K)
        if K.ndim == 0:
            n = positive_int("size", 1 if size is None else size)
            m = n
        elif K.ndim == 2:
            m, n = K.shape
        else:
            raise ShapeError(f"`K` must be a scalar or 2-D; got shape {K.shape}.")
        super().__init__(name, {"in": n}, {"out": m}, feedthrough=True)
        self.K = K

    def output(self, t: float) -> None:
        self.y["out"] = self.K * self.u["in"] if self.K.ndim == 0 else self.K @ self.u["in"]


class Affine(Block):
    """``out = factor * in + offset`` elementwise (``factor`` and ``offset`` scalars or
    vectors of ``size``): a linear transformation or unit conversion on a wire."""

    stateless = True

    def __init__(self, name: str, factor=1.0, offset=0.0, size: int = 1):
        n = positive_int("size", size)
        f = np.atleast_1d(as_array("factor", factor)).ravel()
        o = np.atleast_1d(as_array("offset", offset)).ravel()
        if f.size not in (1, n) or o.size not in (1, n):
            raise ShapeError(f"`factor` and `offset` must be scalars or of size {n}; got "
                             f"sizes {f.size} and {o.size}.")
        self.factor, self.offset = np.broadcast_to(f, (n,)).copy(), np.broadcast_to(o, (n,)).copy()
        super().__init__(name, {"in": n}, {"out": n}, feedthrough=True)

    def output(self, t: float) -> None:
        self.y["out"] = self.factor * self.u["in"] + self.offset


class Sum(Block):
    """``out = sum_i sign_i * in{i}`` with ``signs`` like ``"+-"``; ``size`` is a
    vector length or an array shape (e.g. ``(N, 3)``)."""

    stateless = True

    def __init__(self, name: str, size: int | tuple[int, ...], signs: str = "++"):
        n = size if isinstance(size, tuple) else positive_int("size", size)
        if not signs or set(signs) - {"+", "-"}:
            raise ParameterError(f"`signs` must be a non-empty string of '+' and '-'; "
                                 f"got {signs!r}.")
        super().__init__(name, {f"in{i}": n for i in range(len(signs))}, {"out": n},
                         feedthrough=True)
        self._terms = [(f"in{i}", 1.0 if s == "+" else -1.0) for i, s in enumerate(signs)]

    def output(self, t: float) -> None:
        u = self.u
        acc = np.zeros(self.outputs["out"])
        for p, s in self._terms:
            acc += s * u[p]
        self.y["out"] = acc


class ZeroOrderHold(Block):
    """Sample ``in`` every ``period`` and hold it on ``out``."""

    stateless = True

    def __init__(self, name: str, size: int, period: float):
        super().__init__(name, {"in": positive_int("size", size)}, {"out": size},
                         feedthrough=True, period=period)

    def output(self, t: float) -> None:
        self.y["out"] = self.u["in"].copy()


class UnitDelay(_VectorState, Block):
    """A one-sample memory: ``out(t_k) = in(t_{k-1})`` and ``out(t_0) = x0``.

    It has no direct feedthrough, so placed on a feedback path it breaks an
    algebraic loop (Simulink's *Unit Delay* / *Memory*). With a ``period`` it
    delays by one period instead of one macro step.

    Parameters
    ----------
    name : str
    size : int
        Width of ``in`` and ``out``.
    x0 : float or array_like (size,)
        Output before the first sample has been taken.
    period : float, optional
        Sample period (see :class:`~automaton.block.Block`).
    """

    def __init__(self, name: str, size: int, x0=0.0, period: float | None = None):
        n = positive_int("size", size)
        x = np.atleast_1d(as_array("x0", x0))
        if x.shape not in ((1,), (n,)):
            raise ShapeError(f"`x0` must be a scalar or have shape ({n},); got shape {x.shape}.")
        super().__init__(name, {"in": n}, {"out": n}, period=period)
        self.x0 = np.broadcast_to(x, (n,)).copy()
        self.x = self.x0.copy()

    def output(self, t: float) -> None:
        self.y["out"] = self.x.copy()

    def do_step(self, t: float, h: float) -> None:
        self.x = np.array(self.u["in"], dtype=float)


class StateSpace(_VectorState, Block):
    """An LTI system ``x' = Ax + Bu`` (or ``x+ = Ax + Bu``), ``y = Cx + Du``.

    Built from any python-control LTI system (a ``TransferFunction`` is
    converted with ``control.ss``, so its state is that realisation's) or from
    ``A, B, C, D``. A continuous system is advanced by its exact
    zero-order-hold discretisation over the block's step (the input is held
    over a co-simulation step, so this is exact); a discrete one steps once
    per period, which must equal its ``dt``.
    """

    def __init__(self, name: str, sys=None, *, A=None, B=None, C=None, D=None, x0=None):
        import control

        if sys is None:
            sys = control.ss(A, B, C, D)
        if isinstance(sys, control.LTI) and not isinstance(sys, control.StateSpace):
            try:
                sys = control.ss(sys)
            except Exception as exc:  # noqa: BLE001 - e.g. an FRD has no realisation
                raise ParameterError(f"`sys`: the {type(sys).__name__} cannot be converted to "
                                     f"a state space with control.ss: {exc}") from None
        if not isinstance(sys, control.StateSpace):
            raise ParameterError(f"`sys` must be a python-control LTI system (StateSpace or "
                                 f"TransferFunction); got {type(sys).__name__}. For a "
                                 f"NonlinearIOSystem use NonlinearIOBlock.")
        self.sys = sys
        self.A, self.B = np.asarray(sys.A, float), np.asarray(sys.B, float)
        self.C, self.D = np.asarray(sys.C, float), np.asarray(sys.D, float)
        n, m, p = self.A.shape[0], self.B.shape[1], self.C.shape[0]
        discrete = sys.isdtime(strict=True)
        super().__init__(name, {"in": m}, {"out": p}, feedthrough=bool(np.any(self.D)),
                         period=float(sys.dt) if discrete and sys.dt is not True else None)
        self.discrete = discrete
        self.x0 = np.zeros(n) if x0 is None else as_array("x0", x0, (n,))
        self.x = self.x0.copy()
        self._zoh: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.port_labels = _signal_labels(sys)

    def output(self, t: float) -> None:
        self.y["out"] = self.C @ self.x + self.D @ self.u["in"]

    def _discretised(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        if h not in self._zoh:
            from scipy.linalg import expm

            n, m = self.B.shape
            M = np.zeros((n + m, n + m))
            M[:n, :n], M[:n, n:] = self.A * h, self.B * h
            E = expm(M)
            self._zoh[h] = (E[:n, :n], E[:n, n:])
        return self._zoh[h]

    def do_step(self, t: float, h: float) -> None:
        Ad, Bd = (self.A, self.B) if self.discrete else self._discretised(h)
        self.x = Ad @ self.x + Bd @ self.u["in"]


class NonlinearIOBlock(_VectorState, Block):
    """A python-control ``NonlinearIOSystem`` as a block.

    A continuous system is integrated by ``substeps`` RK4 sub-steps per step
    (:func:`automaton.integrate.rk4`, the integrator of every continuous
    block) with the input held; a discrete one (``dt > 0``) applies its update
    once per period ``dt``. Ports ``in`` (``sys.ninputs``) and ``out``
    (``sys.noutputs``).

    Parameters
    ----------
    name : str
    sys : control.NonlinearIOSystem
    x0 : array_like (sys.nstates,), optional
        Initial state (default zeros).
    params : mapping, optional
        Passed to the system's update and output functions (default
        ``sys.params``).
    substeps : int
        RK4 sub-steps per step (continuous systems).
    feedthrough : bool, optional
        Whether the output function reads ``u``. Default: True when the
        system has an output function, False when its output is its state.
    """

    def __init__(self, name: str, sys, x0=None, *, params: Mapping | None = None,
                 substeps: int = 1, feedthrough: bool | None = None):
        import control

        if not isinstance(sys, control.NonlinearIOSystem):
            raise ParameterError(f"`sys` must be a control.NonlinearIOSystem; got "
                                 f"{type(sys).__name__}.")
        n = sys.nstates
        if feedthrough is None:
            feedthrough = sys.outfcn is not None
        discrete = sys.isdtime(strict=True)
        if discrete and sys.dt is True:
            raise ParameterError("`sys` is discrete with an unspecified sample time (dt=True); "
                                 "give it a numeric dt.")
        super().__init__(name, {"in": sys.ninputs}, {"out": sys.noutputs},
                         feedthrough=feedthrough, period=float(sys.dt) if discrete else None)
        self.sys, self.discrete = sys, discrete
        self.params = dict(sys.params if params is None else params)
        self.substeps = positive_int("substeps", substeps)
        self.x0 = np.zeros(n) if x0 is None else as_array("x0", x0, (n,))
        self.x = self.x0.copy()
        self.port_labels = _signal_labels(sys)

    def _f(self, t, x, u):
        return np.asarray(self.sys.dynamics(t, x, u, self.params), dtype=float).reshape(x.shape)

    def output(self, t: float) -> None:
        self.y["out"] = np.asarray(self.sys.output(t, self.x, self.u["in"], self.params),
                                   dtype=float).reshape(self.outputs["out"])

    def do_step(self, t: float, h: float) -> None:
        if self.discrete:
            self.x = self._f(t, self.x, self.u["in"])
        else:
            self.x = rk4(self._f, t, self.x, h, self.substeps, self.u["in"])


class ODEBlock(_VectorState, Block):
    """``x' = f(t, x, u)`` integrated by ``substeps`` RK4 sub-steps per step.

    Parameters
    ----------
    f : callable ``(t, x, u) -> dx/dt``
        ``u`` is the block's input dict.
    x0 : array_like (n,)
    inputs : mapping of str to int
    output : callable ``(t, x, u) -> array``, optional
        Output ``y`` (default: the state); must not read ``u`` unless
        ``feedthrough`` is set.
    """

    def __init__(self, name: str, f: Callable, x0, inputs: Mapping[str, int] | None = None, *,
                 output: Callable | None = None, n_out: int | None = None,
                 substeps: int = 1, feedthrough: bool = False):
        x0 = as_array("x0", x0, (None,))
        super().__init__(name, inputs, {"y": x0.size if n_out is None else n_out},
                         feedthrough=feedthrough)
        self.f, self.g = f, output
        self.substeps = positive_int("substeps", substeps)
        self.x0 = x0
        self.x = x0.copy()

    def output(self, t: float) -> None:
        self.y["y"] = self.x.copy() if self.g is None else np.asarray(self.g(t, self.x, self.u))

    def do_step(self, t: float, h: float) -> None:
        self.x = rk4(self.f, t, self.x, h, self.substeps, self.u)

    # -- a continuous block (automaton.protocols.Continuous): integrated by another solver
    n_indicators = 0

    @property
    def n_states(self) -> int:
        return int(self.x0.size)

    def continuous_states(self) -> np.ndarray:
        return self.x.copy()

    def set_continuous(self, t: float, x) -> None:
        self._t, self.x = float(t), np.array(x, dtype=float)

    def state_derivatives(self) -> np.ndarray:
        return np.asarray(self.f(self._t, self.x, self.u), dtype=float)

    def event_indicators(self) -> np.ndarray:
        return np.zeros(0)

    def next_event_time(self) -> float:
        return float("inf")

    def handle_event(self, t: float) -> None:
        """No events of its own."""

    def resume(self, t: float) -> None:
        """No events of its own."""


class Recorder(Block):
    """Store its inputs at each of its sample times (``times``, ``data[port]``)."""

    def __init__(self, name: str, inputs: Mapping[str, int], period: float | None = None):
        super().__init__(name, inputs, {}, feedthrough=True, period=period)
        self.times: list[float] = []
        self._data: dict[str, list[np.ndarray]] = {p: [] for p in self.inputs}

    def initialize(self, t0: float) -> None:
        self.times.clear()
        for v in self._data.values():
            v.clear()

    def output(self, t: float) -> None:
        self.times.append(t)
        for p, lst in self._data.items():
            lst.append(np.array(self.u[p]))

    @property
    def data(self) -> dict[str, np.ndarray]:
        """Recorded samples per port, shape (K, n)."""
        return {p: np.array(v).reshape(len(v), *port_shape(self.inputs[p]))
                for p, v in self._data.items()}


def _sizes(sizes: Sequence[int]) -> list[int]:
    if isinstance(sizes, (int, np.integer)) or not len(sizes):
        raise ParameterError(f"`sizes` must be a non-empty list of port widths; got {sizes!r}.")
    return [positive_int(f"sizes[{i}]", n) for i, n in enumerate(sizes)]


class Mux(Block):
    """``out = [in0, in1, ...]``: vectors of ``sizes`` stacked into one."""

    stateless = True

    def __init__(self, name: str, sizes: Sequence[int]):
        sizes = _sizes(sizes)
        super().__init__(name, {f"in{i}": n for i, n in enumerate(sizes)},
                         {"out": sum(sizes)}, feedthrough=True)
        self._in = [f"in{i}" for i in range(len(sizes))]

    def output(self, t: float) -> None:
        self.y["out"] = np.concatenate([np.atleast_1d(self.u[p]) for p in self._in])


class Demux(Block):
    """``in`` split into ``out0``, ``out1``, ... of ``sizes`` (in order)."""

    stateless = True

    def __init__(self, name: str, sizes: Sequence[int]):
        sizes = _sizes(sizes)
        super().__init__(name, {"in": sum(sizes)},
                         {f"out{i}": n for i, n in enumerate(sizes)}, feedthrough=True)
        ends = np.cumsum(sizes)
        self._cuts = [(f"out{i}", int(e - n), int(e))
                      for i, (n, e) in enumerate(zip(sizes, ends, strict=True))]

    def output(self, t: float) -> None:
        u = self.u["in"]
        for p, a, b in self._cuts:
            self.y[p] = u[a:b].copy()


class Selector(Block):
    """``out = in[indices]``: components picked (and repeated or reordered) by 0-based
    index from an ``in`` of ``size``."""

    stateless = True

    def __init__(self, name: str, size: int, indices: Sequence[int]):
        n = positive_int("size", size)
        idx = np.asarray(indices)
        if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer) \
                or idx.min() < 0 or idx.max() >= n:
            raise ParameterError(f"`indices` must be a non-empty list of ints in [0, {n - 1}]; "
                                 f"got {indices!r}.")
        super().__init__(name, {"in": n}, {"out": idx.size}, feedthrough=True)
        self.indices = idx.astype(int)

    def output(self, t: float) -> None:
        self.y["out"] = self.u["in"][self.indices]


class Saturation(Block):
    """``out = clip(in, lower, upper)`` elementwise (bounds scalars or of ``size``;
    ``-inf`` / ``inf`` for a one-sided limit)."""

    stateless = True

    def __init__(self, name: str, size: int, lower=-np.inf, upper=np.inf):
        n = positive_int("size", size)
        lo = np.broadcast_to(np.atleast_1d(np.asarray(lower, float)), (n,)).copy() \
            if np.size(lower) in (1, n) else None
        hi = np.broadcast_to(np.atleast_1d(np.asarray(upper, float)), (n,)).copy() \
            if np.size(upper) in (1, n) else None
        if lo is None or hi is None:
            raise ShapeError(f"`lower` and `upper` must be scalars or of size {n}; got sizes "
                             f"{np.size(lower)} and {np.size(upper)}.")
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
            raise ParameterError(f"`lower` must be <= `upper` (no NaN); got {lower!r} and "
                                 f"{upper!r}.")
        super().__init__(name, {"in": n}, {"out": n}, feedthrough=True)
        self.lower, self.upper = lo, hi

    def output(self, t: float) -> None:
        self.y["out"] = np.clip(self.u["in"], self.lower, self.upper)


class RateTransition(ZeroOrderHold):
    """Move a signal between rates: ``in`` sampled every ``period`` and held on ``out``.

    From a fast block to a slow one (``period`` the slow rate) it samples; from a slow
    one to a fast one it holds the last sample. It is :class:`ZeroOrderHold` under the
    name Simulink users look for; the master's fixed sample times ``t0 + k h`` make
    the transfer deterministic without an extra delay.
    """


class BandLimitedWhiteNoise(Block):
    """Band-limited white noise: a new Gaussian sample every ``period``, held in between.

    Like Simulink's *Band-Limited White Noise*, ``power`` is the height of the
    two-sided power spectral density of the white noise being approximated (units^2
    per Hz), so each sample has variance ``power / period``: the held samples then
    carry the same low-frequency power whatever the sample time (the PSD of the held
    sequence at f << 1/period is ``power``). ``seed`` makes the sequence repeatable;
    the generator's state is part of the block's state (rollback replays the same
    samples).

    Parameters
    ----------
    name : str
    size : int
        Independent channels.
    power : float or array_like (size,)
        Noise power (PSD height), >= 0.
    period : float
        Sample time (s); about a tenth of the smallest time constant it excites.
    seed : int, optional
        Seed of the generator (``numpy.random.default_rng``).
    """

    def __init__(self, name: str, size: int, power=1.0, period: float = 0.1,
                 seed: int | None = None):
        n = positive_int("size", size)
        pw = np.atleast_1d(np.asarray(power, float))
        if pw.size not in (1, n) or np.any(~np.isfinite(pw)) or np.any(pw < 0):
            raise ParameterError(f"`power` must be a number >= 0 or {n} of them; got "
                                 f"{power!r}.")
        super().__init__(name, outputs={"out": n}, period=positive_float("period", period))
        self.scale = np.sqrt(np.broadcast_to(pw, (n,)) / self.period)
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self.x = np.zeros(n)

    def initialize(self, t0: float) -> None:
        self._rng = np.random.default_rng(self.seed)
        self.x = self.scale * self._rng.standard_normal(self.x.size)

    def output(self, t: float) -> None:
        self.y["out"] = self.x.copy()

    def do_step(self, t: float, h: float) -> None:
        self.x = self.scale * self._rng.standard_normal(self.x.size)

    def get_state(self):
        return self.x.copy(), self._rng.bit_generator.state

    def set_state(self, state) -> None:
        self.x = np.array(state[0], dtype=float)
        self._rng.bit_generator.state = state[1]
