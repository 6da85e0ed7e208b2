"""A diagram stepped as one block: :class:`Subsystem`.

The inner diagram runs on its own grid ``t0 + k*step`` (times computed, never
accumulated) with the master's own passes (:class:`automaton.master._Passes`,
Gauss-Seidel): ``output(t)`` is the inner output pass at ``t``, ``do_step(t, h)``
the inner macro steps from ``t`` to ``t + h``. This is how a diagram of blocks
becomes one co-simulation unit, e.g. an exported FMU whose importer sets inputs and
reads outputs several times per communication point.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from .block import Block, port_shape
from .diagram import Diagram
from .exceptions import ParameterError, SimulationError, SimulationTerminated, WiringError
from .master import Master, _Passes
from .protocols import Continuous
from .validate import positive_float

__all__ = ["Subsystem"]

_COUPLINGS = ("weak", "strong")
_METHODS = ("BDF", "LSODA", "Radau", "RK45", "RK23", "DOP853")


class Subsystem(Block):
    """A :class:`Diagram` as a block: its unconnected inputs and chosen outputs become
    the block's ports, and the inner diagram is stepped by the master's passes.

    ``output(t)`` runs the inner output pass at ``t`` (which must be the time the inner
    state is at) from the current inputs. Called again at the same ``t``, it returns at
    once if the inputs are unchanged; with new inputs it first rolls the inner blocks
    back to where they were before the first output pass at ``t`` (an output pass may
    change state: a hybrid automaton jumps there), so the result equals one output pass
    with the final inputs (an importer's fixed-point iteration). ``do_step(t, h)`` runs
    ``h / step`` inner macro steps with the inputs held; if the inputs changed since
    the last output pass at ``t`` (or there was none), that pass is redone first.

    Parameters
    ----------
    name : str
        The block's name.
    diagram : Diagram
        The inner diagram. It is not modified: the Subsystem wires a copy of it (the
        blocks themselves are shared, so a block belongs to one Subsystem or diagram).
    inputs : mapping of str to 'block.port' or a sequence of them
        Each input of the Subsystem and the unconnected inner input(s) it drives; every
        inner input a name lists must have the same shape.
    outputs : mapping of str to 'block.port'
        Each output of the Subsystem and the inner output it shows.
    step : float
        The inner macro step > 0; every inner block's period must be an integer
        multiple of it, and every ``h`` the Subsystem is stepped by too.
    period : float, optional
        The Subsystem's own sample period in an outer diagram (None: every outer step).
    coupling : {'weak', 'strong'}
        'weak' (default): the inner blocks are co-simulated on the inner grid. 'strong':
        the continuous states of every inner block (model-exchange FMUs and
        :class:`~automaton.blocks.ODEBlock`, the :class:`~automaton.protocols.Continuous`
        protocol) are integrated as one ODE by one variable-step solver, the inner
        connections evaluated at every right-hand side with algebraic loops solved there
        (the inner master's 'iterate' passes); the state events (event indicators) and
        time events of every block are located by the solver and handled together: every
        block enters event mode, the discrete states are iterated, the connections
        re-evaluated, then all return to continuous time. The other inner blocks must be
        stateless (gains, sums, tables); blocks with a period are refused.
    method : str
        The solver of a strong coupling: scipy's ``solve_ivp`` methods ('BDF' by
        default, 'LSODA', 'Radau', 'RK45', 'DOP853').
    rtol, atol : float
        Its tolerances.

    Notes
    -----
    The block is feedthrough when an output depends on an input in the same pass (a
    chain of feedthrough inner blocks from an exposed input to an exposed output);
    :attr:`supports_rollback` when every inner block is stateless or can roll back, and
    then :meth:`get_state` holds the inner states before the output pass at the current
    time, so that after :meth:`set_state` the next ``output`` or ``do_step`` recomputes
    it. The first output pass at each time copies the inner states first (the price of
    answering repeated calls). Without rollback, new inputs at a time whose output pass
    has run raise :class:`SimulationError`; note that a Gauss-Seidel master sets the
    inputs of a block without feedthrough after its output, so such a Subsystem needs
    rollback-capable inner blocks there.

    Examples
    --------
    >>> from hycosim.automaton import Diagram, Gain, UnitDelay
    >>> d = Diagram([Gain("k", 2.0), UnitDelay("z", 1, period=0.1)])
    >>> _ = d.connect("k.out", "z.in")
    >>> sub = Subsystem("s", d, inputs={"u": "k.in"}, outputs={"y": "z.out"}, step=0.1)
    >>> sub.feedthrough
    False
    """

    def __init__(self, name: str, diagram: Diagram, *, inputs: Mapping[str, str | Sequence[str]],
                 outputs: Mapping[str, str], step: float, period: float | None = None,
                 coupling: str = "weak", method: str = "BDF", rtol: float = 1e-8,
                 atol: float = 1e-10):
        if not isinstance(diagram, Diagram):
            raise ParameterError(f"`diagram` must be a Diagram; got {type(diagram).__name__}.")
        if coupling not in _COUPLINGS:
            raise ParameterError(f"`coupling` must be one of {_COUPLINGS}; got {coupling!r}.")
        if method not in _METHODS:
            raise ParameterError(f"`method` must be one of {_METHODS}; got {method!r}.")
        self.coupling, self.method = coupling, method
        self.rtol, self.atol = positive_float("rtol", rtol), positive_float("atol", atol)
        self.step = positive_float("step", step)
        inner = Diagram(diagram.blocks.values())
        for c in diagram.connections:
            inner.connect(f"{c.src}.{c.src_port}", f"{c.dst}.{c.dst_port}",
                          transform=c.transform)
        for (bn, p), v in diagram.fixed_inputs.items():
            inner.set_input(f"{bn}.{p}", v)
        blocks = inner.blocks
        in_specs: dict[str, Any] = {}
        # (outer input name, inner block's input dict, inner port), in declaration order
        self._feeds: list[tuple[str, dict, str]] = []
        exposed: set[tuple[str, str]] = set()
        for key, refs in _mapping("inputs", inputs).items():
            for ref in [refs] if isinstance(refs, str) else list(refs):
                bn, p = inner._split(ref, f"inputs[{key!r}]")
                if p not in blocks[bn].inputs:
                    raise WiringError(f"`inputs[{key!r}]`: block {bn!r} has no input {p!r}; "
                                      f"inputs: {sorted(blocks[bn].inputs)}.")
                if (bn, p) in exposed:
                    raise WiringError(f"`inputs[{key!r}]`: {ref} is already exposed.")
                if (bn, p) in inner._wired or (bn, p) in inner.fixed_inputs:
                    raise WiringError(f"`inputs[{key!r}]`: {ref} is connected or has a fixed "
                                      f"value inside the diagram; only a free input can be "
                                      f"exposed.")
                exposed.add((bn, p))
                spec = blocks[bn].inputs[p]
                if key in in_specs and port_shape(in_specs[key]) != port_shape(spec):
                    raise WiringError(f"`inputs[{key!r}]`: {ref} has shape {port_shape(spec)}; "
                                      f"the other inputs of {key!r} have "
                                      f"{port_shape(in_specs[key])}.")
                in_specs[key] = spec
                inner.set_input(ref, np.zeros(port_shape(spec)))
                self._feeds.append((key, blocks[bn].u, p))
        out_specs: dict[str, Any] = {}
        self._shows: list[tuple[str, dict, str]] = []
        for key, ref in _mapping("outputs", outputs).items():
            bn, p = inner._split(ref, f"outputs[{key!r}]")
            if p not in blocks[bn].outputs:
                raise WiringError(f"`outputs[{key!r}]`: block {bn!r} has no output {p!r}; "
                                  f"outputs: {sorted(blocks[bn].outputs)}.")
            out_specs[key] = blocks[bn].outputs[p]
            self._shows.append((key, blocks[bn].y, p))
        # The inner master validates the step, the periods and the wiring (no algebraic
        # loop); its passes are the ones every Master run uses.
        strong = coupling == "strong"
        self._master = Master(inner, self.step, record={}, progress=False,
                              scheme="iterate" if strong else "gauss-seidel",
                              check_outputs=not strong)
        #: the blocks whose states one solver integrates (a strong coupling)
        self._continuous: list = []
        if strong:
            for n in self._master.order:
                b = blocks[n]
                if b.period is not None:
                    raise ParameterError(f"`coupling` = 'strong' integrates continuous "
                                         f"blocks; block {n!r} has a period ({b.period!r}).")
                if isinstance(b, Continuous):
                    self._continuous.append(b)
                elif not b.stateless:
                    raise ParameterError(f"`coupling` = 'strong': block {n!r} is neither "
                                         f"continuous (a model-exchange FMU, an ODEBlock) nor "
                                         f"stateless.")
        self.solver_stats = {"rhs": 0, "events": 0}
        super().__init__(name, in_specs, out_specs, feedthrough=_feedthrough(inner, inputs,
                                                                             outputs),
                         period=period)
        self.diagram = inner
        self._passes: _Passes | None = None
        self._stateful = [blocks[n] for n in self._master.order if not blocks[n].stateless]
        # A sampled block holds its outputs between its samples: they are part of the
        # state a rollback restores, even for a stateless block (a zero-order hold).
        self._held = [blocks[n] for n in self._master.order if blocks[n].period is not None]
        self.stateless = not (self._stateful or self._held)
        self._rollback = all(b.supports_rollback for b in self._stateful)
        self._t0 = 0.0
        self._k = 0                                # the inner step the state is at
        self._seen: list[bytes] | None = None  # inputs of the output pass at _k, if run
        self._snap: tuple | None = None             # inner states before that pass

    @property
    def supports_rollback(self) -> bool:  # type: ignore[override]
        """True when every inner block is stateless or can roll back."""
        return self._rollback

    # -- the block protocol -------------------------------------------------------------------
    def initialize(self, t0: float) -> None:
        self._passes = passes = _Passes(self._master)
        self._t0, self._k, self._seen, self._snap = float(t0), 0, None, None
        for key, bu, p in self._feeds:  # the inputs as they are now
            bu[p] = self.u[key]
        # inner FMUs are initialised together across the inner connections (Master)
        passes.initialize(self._t0)

    def output(self, t: float) -> None:
        k = self._at(t, "output")
        if self._seen is not None:
            if self._same_inputs():
                return
            self._restore("output")
        else:
            self._snap = self._take()
        self._output_pass(k)

    def do_step(self, t: float, h: float) -> None:
        k = self._at(t, "do_step")
        r = float(h) / self.step
        n = int(round(r))
        if n < 1 or abs(r - n) > 1e-9 * max(1.0, r):
            raise ParameterError(f"subsystem {self.name!r}: `h` must be a whole multiple of its "
                                 f"step {self.step!r}; got {h!r}.")
        if self._seen is None or not self._same_inputs():
            if self._seen is not None:
                self._restore("do_step")
            self._output_pass(k)
        passes = self._ready()
        j = 0
        try:
            for j in range(n):
                if j:
                    passes.output(k + j, self._time(k + j))
                if self._continuous:
                    self._integrate(self._time(k + j), self._time(k + j + 1))
                else:
                    passes.step(k + j, self._time(k + j), self.step)
        except (SimulationError, SimulationTerminated):
            raise
        except Exception as exc:
            raise self._failed(k + j, exc) from exc
        self._k, self._seen, self._snap = k + n, None, None

    # -- strong coupling ----------------------------------------------------------------------
    def _integrate(self, t: float, t_end: float) -> None:
        """Integrate every continuous inner block from ``t`` to ``t_end`` as one ODE, the
        inputs held, events located and handled together (see the class's text)."""
        from scipy.integrate import solve_ivp

        passes, cont = self._ready(), self._continuous
        wires = {b.name: [(w[1], w[2], w[4], w[5]) for w in passes.full[b.name]] for b in cont}
        sizes = [int(b.n_states) for b in cont]
        cuts = np.cumsum([0, *sizes])
        parts = [slice(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
        n_z = [int(b.n_indicators) for b in cont]
        stats = self.solver_stats

        def put(tau: float, X: np.ndarray) -> None:
            for b, sl in zip(cont, parts, strict=True):
                b.set_continuous(tau, X[sl])
            passes.output(0, tau)  # every inner output at tau, loops solved
            for b in cont:
                for u, ip, y, op in wires[b.name]:
                    u[ip] = y[op]

        def rhs(tau: float, X: np.ndarray) -> np.ndarray:
            stats["rhs"] += 1
            put(tau, X)
            return np.concatenate([b.state_derivatives() for b in cont]) if cont else X

        def indicators(tau: float, X: np.ndarray) -> np.ndarray:
            put(tau, X)
            return np.concatenate([b.event_indicators() for b in cont])

        def events_from(tc: float, X: np.ndarray, t_next: float) -> list:
            """One terminal event per indicator. An indicator at zero where the segment
            starts (left there by the event just handled) counts only when it comes back:
            its direction is the opposite of the way it leaves zero."""
            if not sum(n_z):
                return []
            z0 = indicators(tc, X)
            dirs = np.zeros(z0.size)
            near = np.abs(z0) <= 1e-9
            if near.any():
                d = 1e-6 * max(t_next - tc, 1e-9)
                z1 = indicators(tc + d, X + d * rhs(tc, X))
                dirs[near] = -np.sign(z1[near])
            out = []
            for i in range(z0.size):
                def ev(tau, X, i=i):
                    return float(indicators(tau, X)[i])
                ev.terminal = True  # type: ignore[attr-defined]
                ev.direction = float(dirs[i])  # type: ignore[attr-defined]
                out.append(ev)
            return out

        X = np.concatenate([b.continuous_states() for b in cont])
        tc, tol = float(t), 1e-12 * max(1.0, abs(t_end))
        while tc < t_end - tol:
            t_event = min([b.next_event_time() for b in cont] + [np.inf])
            t_next = min(t_end, t_event)
            events = events_from(tc, X, t_next)
            z_start = indicators(tc, X) if events else None
            if t_next > tc + tol:
                sol = solve_ivp(rhs, (tc, t_next), X, method=self.method, rtol=self.rtol,
                                atol=self.atol, events=events or None,
                                dense_output=bool(events))
                if sol.status == -1:
                    raise SimulationError(f"subsystem {self.name!r}: the {self.method} solver "
                                          f"failed at t = {float(sol.t[-1]):.9g} s: "
                                          f"{sol.message}", t=float(sol.t[-1]), block=self.name)
                hit = sol.status == 1
                if hit:
                    k = min((k for k, te in enumerate(sol.t_events) if len(te)),
                            key=lambda k: sol.t_events[k][0])
                    tc, X = float(sol.t_events[k][0]), np.array(sol.y_events[k][0])
                    # the event's right side, where the indicator has changed sign (a
                    # model tests its condition there, e.g. h <= 0)
                    assert z_start is not None
                    before = np.sign(z_start[k]) if abs(z_start[k]) > 1e-9 else \
                        -events[k].direction
                    d = 1e-12 * max(1.0, abs(tc))
                    for _ in range(60):
                        if np.sign(indicators(tc, X)[k]) != before or tc + d > t_next:
                            break
                        tc += d
                        X = np.asarray(sol.sol(tc), dtype=float)
                        d *= 2.0
                else:
                    tc, X = t_next, sol.y[:, -1].copy()
            else:
                hit, tc = False, t_next
            put(tc, X)
            step_event = any([b.completed_step() for b in cont if hasattr(b, "completed_step")])
            if hit or step_event or abs(tc - t_event) <= tol:
                stats["events"] += 1
                for b in cont:  # every block enters event mode and iterates, together
                    b.handle_event(tc)
                passes.output(0, tc)  # the discrete changes cross the connections
                for b in cont:
                    for u, ip, y, op in wires[b.name]:
                        u[ip] = y[op]
                    b.resume(tc)
                X = np.concatenate([b.continuous_states() for b in cont])
        put(t_end, X)

    def get_state(self) -> Any:
        """The inner step index and the inner states before the output pass at it."""
        self._ready()
        snap = self._snap if self._seen is not None else self._take()
        if snap is None:
            raise SimulationError(f"subsystem {self.name!r} cannot roll back: "
                                  f"{self._unrollable()} cannot (get_state/set_state).",
                                  block=self.name)
        return self._k, snap

    def set_state(self, state: Any) -> None:
        """Restore a state from :meth:`get_state`; the next pass recomputes the outputs."""
        self._ready()
        if not (isinstance(state, tuple) and len(state) == 2):
            raise ParameterError(f"subsystem {self.name!r}: `state` must be what get_state() "
                                 f"returned; got {type(state).__name__}.")
        k, snap = state
        self._put(snap)
        self._k, self._seen, self._snap = int(k), None, None

    def close(self) -> None:
        if self._passes is not None:
            Master._close(self._passes.blocks)

    # -- helpers ------------------------------------------------------------------------------
    def _ready(self) -> _Passes:
        if self._passes is None:
            raise SimulationError(f"subsystem {self.name!r} is not initialized; call "
                                  f"initialize(t0) first.", block=self.name)
        return self._passes

    def _time(self, k: int) -> float:
        return self._t0 + k * self.step

    def _at(self, t: float, call: str) -> int:
        """The inner step of ``t``, which must be on the grid and where the state is (an
        importer's time may be a sum of steps, ulps away from ``t0 + k*step``)."""
        self._ready()
        r = (float(t) - self._t0) / self.step
        k = int(round(r))
        if abs(r - k) > 1e-9 * max(1.0, abs(r)) or k != self._k:
            raise SimulationError(f"subsystem {self.name!r}: {call} at t = {t!r}, but its state "
                                  f"is at t = {self._time(self._k)!r} (grid t0 + k*{self.step!r}"
                                  f", t0 = {self._t0!r}).", t=float(t), block=self.name)
        return k

    def _same_inputs(self) -> bool:
        # bytes: a cheap exact test for small inputs (np.array_equal costs microseconds)
        seen, u = self._seen, self.u
        return seen is not None and all(s == np.asarray(u[key], dtype=float).tobytes()
                                        for s, key in zip(seen, self.inputs, strict=True))

    def _take(self) -> tuple | None:
        if not self._rollback:
            return None
        return ([b.get_state() for b in self._stateful],
                [{p: np.array(v, copy=True) for p, v in b.y.items()} for b in self._held])

    def _put(self, snap: tuple) -> None:
        states, held = snap
        for b, s in zip(self._stateful, states, strict=True):
            b.set_state(s)
        for b, y in zip(self._held, held, strict=True):
            b.y.update({p: v.copy() for p, v in y.items()})

    def _unrollable(self) -> str:
        return ", ".join(repr(b.name) for b in self._stateful if not b.supports_rollback)

    def _restore(self, call: str) -> None:
        if self._snap is None:
            raise SimulationError(f"subsystem {self.name!r}: {call} with new inputs at "
                                  f"t = {self._time(self._k)!r} needs the inner blocks rolled "
                                  f"back to before that time's output pass, but "
                                  f"{self._unrollable()} cannot (get_state/set_state).",
                                  t=self._time(self._k), block=self.name)
        self._put(self._snap)

    def _output_pass(self, k: int) -> None:
        passes, u = self._ready(), self.u
        for key, bu, p in self._feeds:
            bu[p] = u[key]
        self._seen = None  # until the pass completes
        try:
            passes.output(k, self._time(k))
        except (SimulationError, SimulationTerminated):
            raise
        except Exception as exc:
            raise self._failed(k, exc) from exc
        self._seen = [np.asarray(u[key], dtype=float).tobytes() for key in self.inputs]
        for key, by, p in self._shows:
            self.y[key] = by[p]

    def _failed(self, k: int, exc: Exception) -> SimulationError:
        passes = self._ready()
        inner, passes.current = passes.current, None
        where = "" if inner is None else f", block {inner.name!r}"
        t = self._time(k)
        return SimulationError(f"subsystem {self.name!r}{where} failed at t = {t:.6g} s: "
                               f"{type(exc).__name__}: {exc}", t=t, block=self.name)


def _mapping(param: str, value: Any) -> Mapping:
    if not isinstance(value, Mapping):
        raise ParameterError(f"`{param}` must be a mapping of port names to 'block.port'; "
                             f"got {type(value).__name__}.")
    return value


def _feedthrough(d: Diagram, inputs: Mapping, outputs: Mapping) -> bool:
    """Whether an exposed output depends on an exposed input within one output pass: a
    path of connections into feedthrough blocks from a block fed by an input."""
    fed = {ref.split(".")[0] for refs in inputs.values()
           for ref in ([refs] if isinstance(refs, str) else refs)}
    reached = {n for n in fed if d.blocks[n].feedthrough}
    succ = d._feedthrough_edges()
    todo = list(reached)
    while todo:
        for m in succ[todo.pop()]:
            if m not in reached:
                reached.add(m)
                todo.append(m)
    return any(ref.split(".")[0] in reached for ref in outputs.values())
