"""State estimators as blocks: a discrete Luenberger observer and a discrete Kalman filter.

Both estimate the state of ``x+ = A x + B u + G w``, ``y = C x + D u + v`` from the
measurement ``y`` and the applied input ``u``, for one plant or N (``instances``), and write
the one-step prediction ``x_hat(k|k-1)`` on their output ``x``, the port a state-feedback
controller (:class:`~components.control.blocks.MPCController`, ...) reads::

    x_hat(k+1|k) = A x_hat(k|k-1) + B u_k + L_k (y_k - C x_hat(k|k-1) - D u_k)

The estimate at t_k depends on the samples up to t_{k-1} only, so the blocks have no direct
feedthrough: a controller that feeds ``u`` back to them closes no algebraic loop. (The
filtered estimate ``x_hat(k|k)`` would need ``u_k`` in the same step; it is
``x_hat(k|k-1) + K_k (y_k - C x_hat(k|k-1) - D u_k)`` with the :attr:`KalmanFilter.K`
gain.)

The model is a python-control ``StateSpace`` (continuous ones discretised with ``dt`` by
zero-order hold, :func:`~components.control.lti.discrete_model`) or the matrices; the
blocks run at the model's sample time (``period = dt``).
"""

from __future__ import annotations

import numpy as np
from hycosim.automaton.block import Block
from hycosim.automaton.exceptions import ParameterError, ShapeError
from hycosim.automaton.validate import as_array, positive_float, positive_int

from .lti import discrete_model

__all__ = ["LuenbergerObserver", "KalmanFilter"]


def _model(sys, A, B, C, D, dt) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """(A, B, C, D, dt) from a python-control system or from the matrices."""
    if sys is not None:
        if any(M is not None for M in (A, B, C, D)):
            raise ParameterError("give either `sys` or the matrices `A`, `B`, `C`, `D`; got "
                                 "both.")
        m = discrete_model(sys, dt)
        return m.A, m.B, m.C, m.D, m.dt
    if A is None or B is None or C is None:
        raise ParameterError("`A`, `B` and `C` must be given when `sys` is None; got "
                             f"A={'set' if A is not None else None}, "
                             f"B={'set' if B is not None else None}, "
                             f"C={'set' if C is not None else None}.")
    if dt is None:
        raise ParameterError("`dt` must be given with the matrices (the sample time they "
                             "describe); got None.")
    A = as_array("A", A)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ShapeError(f"`A` must be square (n, n); got shape {A.shape}.")
    n = A.shape[0]
    B = as_array("B", B, (n, None))
    C = as_array("C", C, (None, n))
    D = np.zeros((C.shape[0], B.shape[1])) if D is None else \
        as_array("D", D, (C.shape[0], B.shape[1]))
    return A, B, C, D, positive_float("dt", dt)


class _Estimator(Block):
    """Ports, per-instance estimate and the predictor update; a subclass gives ``L_k``."""

    def __init__(self, name: str, A, B, C, D, dt: float, x0, instances: int | None):
        self.A, self.B, self.C, self.D = A, B, C, D
        self.dt = float(dt)
        n, m, p = A.shape[0], B.shape[1], C.shape[0]
        self.n, self.m, self.p = n, m, p
        self.batched = instances is not None
        self.N = positive_int("instances", instances) if self.batched else 1

        def port(k: int):
            return (self.N, k) if self.batched else k

        super().__init__(name, {"y": port(p), "u": port(m)}, {"x": port(n)}, period=self.dt)
        self.x0 = np.zeros(n) if x0 is None else as_array("x0", x0, (n,))
        self.xhat = np.tile(self.x0, (self.N, 1))
        self._AT, self._BT, self._CT, self._DT = A.T.copy(), B.T.copy(), C.T.copy(), D.T.copy()

    @property
    def design_period(self) -> float:
        """The sample time of the model (the master refuses another period)."""
        return self.dt

    def initialize(self, t0: float) -> None:
        self.xhat[:] = self.x0

    def output(self, t: float) -> None:
        self.y["x"] = self.xhat.copy() if self.batched else self.xhat[0].copy()

    def _gain(self) -> np.ndarray:
        """The predictor gain L_k (n, p) of this sample (advances a time-varying filter)."""
        raise NotImplementedError

    def do_step(self, t: float, h: float) -> None:
        Y = self.u["y"].reshape(self.N, self.p)
        U = self.u["u"].reshape(self.N, self.m)
        innovation = Y - self.xhat @ self._CT - U @ self._DT
        L = self._gain()
        self.xhat = self.xhat @ self._AT + U @ self._BT + innovation @ L.T

    def get_state(self):
        return self.xhat.copy()

    def set_state(self, state) -> None:
        self.xhat = np.array(state, dtype=float).reshape(self.N, self.n)


class LuenbergerObserver(_Estimator):
    """A discrete Luenberger observer with a constant gain ``L`` (predictor form, see the
    module docstring).

    Parameters
    ----------
    name : str
    sys : control.StateSpace, optional
        The plant model (continuous: discretised with ``dt``). Or the matrices:
    A, B, C, D : arrays, optional
        ``(n, n), (n, m), (p, n), (p, m)`` of the discrete model at ``dt`` (D default 0).
    dt : float
        The sample time (s); the block's period.
    L : array (n, p), optional
        The observer gain; ``A - L C`` must be Schur stable.
    poles : array (n,), optional
        Instead of ``L``: the eigenvalues of ``A - L C`` (placed with
        ``scipy.signal.place_poles`` on the dual system; complex poles in conjugate pairs).
    x0 : array (n,), optional
        The initial estimate (default 0).
    instances : int, optional
        N plants ((N, k) ports), one design.
    """

    def __init__(self, name: str, sys=None, *, A=None, B=None, C=None, D=None,
                 dt: float | None = None, L=None, poles=None, x0=None,
                 instances: int | None = None):
        A, B, C, D, dt = _model(sys, A, B, C, D, dt)
        n, p = A.shape[0], C.shape[0]
        if (L is None) == (poles is None):
            raise ParameterError("give exactly one of `L` (the gain) and `poles` (the "
                                 f"eigenvalues of A - L C); got L={L!r}, poles={poles!r}.")
        if L is None:
            from scipy.signal import place_poles

            wanted = np.atleast_1d(np.asarray(poles, dtype=complex))
            if wanted.shape != (n,):
                raise ShapeError(f"`poles` must have n = {n} entries; got {wanted.size}.")
            try:
                L = place_poles(A.T, C.T, wanted).gain_matrix.T
            except ValueError as exc:  # unobservable, or a pole repeated beyond rank C
                raise ParameterError(f"`poles` {wanted.tolist()} cannot be placed: {exc}") \
                    from None
        self.L = as_array("L", L, (n, p))
        rho = float(np.max(np.abs(np.linalg.eigvals(A - self.L @ C))))
        if rho >= 1.0:
            raise ParameterError(f"`L` must make A - L C Schur stable; its spectral radius is "
                                 f"{rho:.6g} >= 1.")
        super().__init__(name, A, B, C, D, dt, x0, instances)

    def _gain(self) -> np.ndarray:
        return self.L


class KalmanFilter(_Estimator):
    """A discrete Kalman filter: steady state (the gain of the algebraic Riccati equation)
    or time-varying (the covariance propagated from ``P0``), predictor form.

    Noise model ``x+ = A x + B u + G w``, ``y = C x + D u + v`` with ``w ~ (0, Q)``,
    ``v ~ (0, R)`` white and uncorrelated. The steady-state predictor gain is
    ``L = A P C' (C P C' + R)^-1`` with ``P`` the prior covariance solving the DARE
    ``P = A P A' - A P C' (C P C' + R)^-1 C P A' + G Q G'`` (``scipy.linalg.
    solve_discrete_are``; python-control's ``dlqe`` returns the same ``L`` and ``P``).
    The time-varying filter runs, per sample, ``K = P C' S^-1`` with ``S = C P C' + R``,
    ``P := (I - K C) P (I - K C)' + K R K'`` (Joseph form), ``P := A P A' + G Q G'`` and
    ``L_k = A K``; its ``P`` tends to the steady state's. The covariance does not depend
    on the data, so N instances share one.

    Parameters
    ----------
    name : str
    sys, A, B, C, D, dt, x0, instances :
        As :class:`LuenbergerObserver`.
    Q : array (nw, nw)
        Process-noise covariance (positive semidefinite).
    R : array (p, p)
        Measurement-noise covariance (positive definite).
    G : array (n, nw), optional
        Process-noise input (default the identity, nw = n).
    steady : bool
        The steady-state filter (default) or the time-varying one.
    P0 : array (n, n), optional
        The time-varying filter's initial prior covariance (default ``Q`` through ``G``:
        ``G Q G'``); ignored by the steady-state filter.
    """

    def __init__(self, name: str, sys=None, *, A=None, B=None, C=None, D=None,
                 dt: float | None = None, Q, R, G=None, steady: bool = True, P0=None, x0=None,
                 instances: int | None = None):
        A, B, C, D, dt = _model(sys, A, B, C, D, dt)
        n, p = A.shape[0], C.shape[0]
        G = np.eye(n) if G is None else as_array("G", G, (n, None))
        Q = as_array("Q", Q, (G.shape[1], G.shape[1]))
        R = as_array("R", R, (p, p))
        if np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) < -1e-12:
            raise ParameterError(f"`Q` must be positive semidefinite; got eigenvalues "
                                 f"{np.linalg.eigvalsh(0.5 * (Q + Q.T)).tolist()}.")
        if np.min(np.linalg.eigvalsh(0.5 * (R + R.T))) <= 0:
            raise ParameterError(f"`R` must be positive definite; got eigenvalues "
                                 f"{np.linalg.eigvalsh(0.5 * (R + R.T)).tolist()}.")
        self.G, self.Q, self.R = G, Q, R
        self.GQG = G @ Q @ G.T
        self.steady = bool(steady)
        from scipy.linalg import solve_discrete_are

        try:
            P = solve_discrete_are(A.T, C.T, self.GQG, R)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ParameterError(f"the Riccati equation of (A, C, G Q G', R) has no "
                                 f"stabilising solution (is (A, C) detectable?): {exc}") from None
        #: the steady-state prior covariance, filter gain K and predictor gain L = A K
        self.P_steady = 0.5 * (P + P.T)
        self.K_steady = np.linalg.solve(C @ P @ C.T + R, C @ P).T
        self.L_steady = A @ self.K_steady
        self.P0 = self.GQG.copy() if P0 is None else as_array("P0", P0, (n, n))
        #: the current prior covariance P(k|k-1) and filter gain K_k
        self.P = self.P_steady.copy() if self.steady else self.P0.copy()
        self.K = self.K_steady.copy()
        super().__init__(name, A, B, C, D, dt, x0, instances)

    def initialize(self, t0: float) -> None:
        super().initialize(t0)
        self.P = self.P_steady.copy() if self.steady else self.P0.copy()
        self.K = self.K_steady.copy() if self.steady else self._filter_gain(self.P)

    def _filter_gain(self, P: np.ndarray) -> np.ndarray:
        C = self.C
        return np.linalg.solve(C @ P @ C.T + self.R, C @ P).T

    def _gain(self) -> np.ndarray:
        if self.steady:
            return self.L_steady
        P, C = self.P, self.C
        K = self._filter_gain(P)
        IKC = np.eye(self.n) - K @ C
        P = IKC @ P @ IKC.T + K @ self.R @ K.T
        P = self.A @ P @ self.A.T + self.GQG
        self.K, self.P = K, 0.5 * (P + P.T)
        return self.A @ K

    def get_state(self):
        return super().get_state(), self.P.copy(), self.K.copy()

    def set_state(self, state) -> None:
        x, P, K = state
        super().set_state(x)
        self.P, self.K = np.array(P, dtype=float), np.array(K, dtype=float)
