"""Disturbance sources (D10): each a block with output ``out`` (3), a start
time, a seed where random, and a :meth:`bound` (per-axis magnitude bound,
what the tube's disturbance set W is built from). With ``instances = N`` the
output is ``(N, 3)``, one row per agent (the white noise draws each agent
from its own seeded stream, the same numbers a single-agent source with that
seed gives).

Rotor faults are efficiency factors of the mixer: see
:class:`components.quadrotor.mixer.RotorFault`.
"""

from __future__ import annotations

import numpy as np
from hycosim.automaton.block import Block
from hycosim.automaton.validate import as_array, nonnegative_float, positive_float, positive_int

__all__ = ["WhiteNoise", "ConstantDisturbance", "Sinusoid", "VertexSquareWave",
           "most_sensitive_frequency"]


class _Source(Block):
    def __init__(self, name: str, t_start: float, instances: int | None = None):
        self.N = 1 if instances is None else positive_int("instances", instances)
        self.batched = instances is not None
        super().__init__(name, outputs={"out": (self.N, 3) if self.batched else 3})
        self.t_start = nonnegative_float("t_start", t_start)
        self._zero = np.zeros((self.N, 3) if self.batched else 3)

    def _on(self, t: float) -> bool:
        return t >= self.t_start - 1e-12

    def bound(self) -> np.ndarray:  # pragma: no cover - every source overrides
        raise NotImplementedError


class WhiteNoise(_Source):
    """Zero-mean Gaussian samples, one per step, clipped at ``clip`` sigma
    (so the noise is bounded, as the tube needs), from ``t_start`` on.

    ``sigma`` (3,) in the signal's unit (rad/s^2 on the attitude axes).
    ``seed`` seeds the stream of one source; ``seeds`` (N,) the streams of a
    batched one (default ``seed + i``). Samples are drawn in chunks of
    ``chunk`` steps per stream, which gives the same sequence as one draw per
    step.
    """

    def __init__(self, name: str, sigma, *, t_start: float = 0.0, seed: int = 0,
                 clip: float = 3.0, instances: int | None = None, seeds=None,
                 chunk: int = 256):
        super().__init__(name, t_start, instances)
        self.sigma = np.broadcast_to(as_array("sigma", sigma), (3,)).copy()
        if np.any(self.sigma < 0):
            from hycosim.automaton.exceptions import ParameterError
            raise ParameterError(f"`sigma` must be >= 0 per axis; got {self.sigma.tolist()}.")
        self.clip = positive_float("clip", clip)
        self.seed = int(seed)
        self.seeds = [self.seed + i for i in range(self.N)] if seeds is None else \
            [int(v) for v in seeds]
        if len(self.seeds) != self.N:
            from hycosim.automaton.exceptions import ShapeError
            raise ShapeError(f"`seeds` must hold {self.N} seeds; got {len(self.seeds)}.")
        self.chunk = positive_int("chunk", chunk)
        self._rngs: list = []
        self._seeded: list | None = None  # the generators' seeded states, once drawn from
        self.initialize(0.0)

    def initialize(self, t0: float) -> None:
        # Each agent's stream is default_rng(its seed), as it always was: the same numbers
        # whatever N and from each seed alone. The generators are seeded once, at the first
        # draw (some 6 us per agent), and a later initialize rewinds them to their seeded
        # states (under 1 us per agent) instead of seeding them again.
        if self._seeded is not None:
            for g, st in zip(self._rngs, self._seeded, strict=True):
                g.bit_generator.state = st
        self._buf = np.zeros((self.N, self.chunk, 3))
        #: the chunk's outputs, step by step: (chunk, N, 3), sigma * the clipped draws
        self._out = np.zeros((self.chunk, self.N, 3))
        self._k = self.chunk  # next unused row of the buffer

    def _generators(self) -> list:
        if self._seeded is None:
            self._rngs = [np.random.default_rng(s) for s in self.seeds]
            self._seeded = [g.bit_generator.state for g in self._rngs]
        return self._rngs

    def output(self, t: float) -> None:
        if not self._on(t):
            self.y["out"] = self._zero
            return
        if self._k == self.chunk:
            for g, row in zip(self._generators(), self._buf, strict=True):
                g.standard_normal(out=row)
            np.clip(self._buf, -self.clip, self.clip, out=self._buf)
            self._scale()
            self._k = 0
        # a view of the chunk's row (it holds until the chunk is drawn anew, after the
        # next output, as the block protocol asks of an output): no array per step
        z = self._out[self._k]
        self._k += 1
        self.y["out"] = z if self.batched else z[0]

    def _scale(self) -> None:
        """The chunk's outputs: each step's row of sigma * draw, computed for the whole
        chunk at once (the same products as one step at a time)."""
        np.multiply(self.sigma, self._buf.transpose(1, 0, 2), out=self._out)

    def bound(self) -> np.ndarray:
        return self.clip * self.sigma

    def get_state(self):
        return [g.bit_generator.state for g in self._generators()], self._buf.copy(), self._k

    def set_state(self, state) -> None:
        rngs, buf, self._k = state
        for g, st in zip(self._generators(), rngs, strict=True):
            g.bit_generator.state = st
        self._buf[:] = buf
        self._scale()


class ConstantDisturbance(_Source):
    """A constant ``value`` (3,) from ``t_start`` on."""

    stateless = True

    def __init__(self, name: str, value, *, t_start: float = 0.0,
                 instances: int | None = None):
        super().__init__(name, t_start, instances)
        self.value = as_array("value", value, (3,))
        self._on_value = np.broadcast_to(self.value, self._zero.shape).copy()

    def output(self, t: float) -> None:
        self.y["out"] = self._on_value if self._on(t) else self._zero

    def bound(self) -> np.ndarray:
        return np.abs(self.value)


class Sinusoid(_Source):
    """``amplitude * sin(2 pi f (t - t_start) + phase)`` per axis, from ``t_start``."""

    stateless = True

    def __init__(self, name: str, amplitude, frequency, *, phase=0.0, t_start: float = 0.0,
                 instances: int | None = None):
        super().__init__(name, t_start, instances)
        self.amplitude = np.broadcast_to(as_array("amplitude", amplitude), (3,)).copy()
        self.frequency = np.broadcast_to(as_array("frequency", frequency), (3,)).copy()
        self.phase = np.broadcast_to(as_array("phase", phase), (3,)).copy()

    def output(self, t: float) -> None:
        if self._on(t):
            w = 2 * np.pi * self.frequency * (t - self.t_start) + self.phase
            v = self.amplitude * np.sin(w)
            self.y["out"] = np.broadcast_to(v, self._zero.shape).copy() if self.batched else v
        else:
            self.y["out"] = self._zero

    def bound(self) -> np.ndarray:
        return np.abs(self.amplitude)


class VertexSquareWave(_Source):
    """W's worst case: per axis ``+-amplitude`` (a vertex of the box W), switching sign as a
    square wave of ``frequency`` (Hz, per axis; a batched source's may be (N, 3), per agent
    and axis) from ``t_start``, with a seeded phase per
    agent and axis (uniform in [0, 2 pi), from ``default_rng(seed)``; ``seeds`` (N,) for a
    batched source, default ``seed + i``). On the attitude accelerations with
    ``amplitude`` = the tube's noise bound, every sample's w is a vertex of the tube's W,
    and the square wave puts its power at the frequency the loop amplifies most
    (:func:`most_sensitive_frequency`)."""

    stateless = True

    def __init__(self, name: str, amplitude, frequency, *, t_start: float = 0.0,
                 seed: int = 0, instances: int | None = None, seeds=None):
        super().__init__(name, t_start, instances)
        self.amplitude = np.broadcast_to(as_array("amplitude", amplitude), (3,)).copy()
        f = as_array("frequency", frequency)
        # per axis, or (a batched source) per agent and axis: tuning groups whose loops
        # are most sensitive at other frequencies
        per_agent = self.batched and f.ndim == 2
        if per_agent and f.shape != (self.N, 3):
            from hycosim.automaton.exceptions import ShapeError
            raise ShapeError(f"`frequency` must have shape (3,) or ({self.N}, 3); got "
                             f"{f.shape}.")
        self.frequency: np.ndarray = f.copy() if per_agent else np.broadcast_to(f, (3,)).copy()
        if np.any(self.amplitude < 0) or np.any(self.frequency <= 0):
            from hycosim.automaton.exceptions import ParameterError
            raise ParameterError(f"`amplitude` must be >= 0 and `frequency` > 0 per axis; got "
                                 f"{self.amplitude.tolist()} and {self.frequency.tolist()}.")
        seeds = [int(seed) + i for i in range(self.N)] if seeds is None else \
            [int(v) for v in seeds]
        if len(seeds) != self.N:
            from hycosim.automaton.exceptions import ShapeError
            raise ShapeError(f"`seeds` must hold {self.N} seeds; got {len(seeds)}.")
        self.phase = np.array([np.random.default_rng(v).uniform(0, 2 * np.pi, 3) for v in seeds])

    def output(self, t: float) -> None:
        if not self._on(t):
            self.y["out"] = self._zero
            return
        # sign of the sine, +1 at its zeros: every sample on a vertex
        s = np.sin(2 * np.pi * self.frequency * (t - self.t_start) + self.phase)  # type: ignore[operator]
        v = self.amplitude * np.where(s >= 0, 1.0, -1.0)
        self.y["out"] = v if self.batched else v[0]

    def bound(self) -> np.ndarray:
        return np.abs(self.amplitude)


def most_sensitive_frequency(A, B, Kx, Ku, Bw, Ce, dt: float, points: int = 4000
                             ) -> tuple[float, float]:
    """The frequency (Hz) of the largest gain from a disturbance ``w`` to an error ``e``
    of the loop ``x+ = A x + B u + Bw w``, ``u = u_prev + Kx x + Ku u_prev`` (an MPC's
    unconstrained first move, which acts on the increment), ``e = Ce x``: the peak of
    ``|Ce (zI - A_cl)^-1 Bw_cl|`` on ``z = exp(j 2 pi f dt)`` over a grid of ``points``
    frequencies up to Nyquist (SISO: ``Bw`` (n,), ``Ce`` (n,)). Returns ``(f, gain)``."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n, m = B.shape
    Acl = np.block([[A + B @ Kx, B @ (np.eye(m) + Ku)], [Kx, np.eye(m) + Ku]])
    bw = np.concatenate([np.asarray(Bw, dtype=float), np.zeros(m)])
    ce = np.concatenate([np.asarray(Ce, dtype=float), np.zeros(m)])
    f = np.linspace(0.5 / (points * dt), 0.5 / dt, points, endpoint=False)
    eye = np.eye(n + m)
    # every frequency's resolvent in one stacked solve (LAPACK's gesv per matrix, as one
    # solve per frequency would call it)
    M = np.exp(2j * np.pi * f * dt)[:, None, None] * eye - Acl
    gain = np.abs(np.linalg.solve(M, np.broadcast_to(bw, (points, n + m))[..., None])[..., 0]
                  @ ce)
    k = int(np.argmax(gain))
    return float(f[k]), float(gain[k])
