"""Gauss-Newton MPC on the nonlinear attitude model (D4; eqs. 36-42).

The prediction keeps the gyroscopic terms of (15)-(17):
``e''_phi = (tau1 + (Iy - Iz) e'_theta e'_psi) / Ix`` (and cyclically), with the
rates taken as the error rates (the reference rates are not predicted). One
RK4 step per sample, input held. The cost of :class:`~components.control.mpc.LinearMPC`
is written as a sum of squared residuals ``f = ||r(dU)||^2`` (eq. 36) with
``r = [sqrt(Q) x_1 .. sqrt(Q) x_Np, sqrt(R) du_0 .. sqrt(R) du_{Nc-1}]``; each
Gauss-Newton iteration approximates the Hessian by ``2 J'J`` (eq. 42) and
solves the QP ``min ||r + J p||^2`` over the step ``p`` with the same hard bounds
on u and du, then moves ``dU + alpha p`` with ``alpha`` from an Armijo
backtracking line search (eq. 40; ``c1`` in (0, 1)) or a fixed step (the
paper's alpha = 0.2). When the gyroscopic terms vanish the model is the
linear one and the first full step lands on the QP solution.
"""

from __future__ import annotations

import time

import numpy as np
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.validate import as_array, in_range, positive_float, positive_int

__all__ = ["GaussNewtonMPC", "attitude_flow"]


def attitude_flow(xi: np.ndarray, tau: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """d/dt [e, e'] of the attitude error with the gyroscopic terms of (15)-(17)."""
    Ix, Iy, Iz = inertia
    p, q, r = xi[3], xi[4], xi[5]
    return np.array([p, q, r, (tau[0] + (Iy - Iz) * q * r) / Ix,
                     (tau[1] + (Iz - Ix) * p * r) / Iy, (tau[2] + (Ix - Iy) * q * p) / Iz])


class GaussNewtonMPC:
    """Nonlinear attitude MPC solved by constrained Gauss-Newton iterations.

    Parameters
    ----------
    inertia : (3,)
    Ts : float
    Np, Nc, Q, R, u_min, u_max, du_min, du_max :
        As :class:`~components.control.mpc.LinearMPC`.
    alpha : float, optional
        Fixed step length in (0, 1]; ``None`` (default) runs the Armijo line search.
    c1 : float
        Armijo constant in (0, 1).
    max_iter : int
    tol : float
        Stop when the relative cost decrease is below ``tol``.
    """

    def __init__(self, inertia, Ts, Np, Nc, Q, R, u_min, u_max, du_min, du_max, *,
                 alpha: float | None = None, c1: float = 1e-4, max_iter: int = 20,
                 tol: float = 1e-10):
        self.I = as_array("inertia", inertia, (3,))
        self.Ts = positive_float("Ts", Ts)
        self.Np, self.Nc = positive_int("Np", Np), positive_int("Nc", Nc)
        if self.Nc > self.Np:
            raise ParameterError(f"`Nc` must be <= `Np` = {self.Np}; got {self.Nc}.")
        self.Qh = np.linalg.cholesky(as_array("Q", Q, (6, 6)) + 1e-14 * np.eye(6)).T
        self.Rh = np.linalg.cholesky(as_array("R", R, (3, 3))).T
        self.u_min, self.u_max = as_array("u_min", u_min, (3,)), as_array("u_max", u_max, (3,))
        self.du_min, self.du_max = as_array("du_min", du_min, (3,)), as_array("du_max", du_max,
                                                                            (3,))
        self.alpha = None if alpha is None else in_range("alpha", alpha, 1e-6, 1.0)
        self.c1 = in_range("c1", c1, 1e-12, 1.0 - 1e-12)
        self.max_iter = positive_int("max_iter", max_iter)
        self.tol = positive_float("tol", tol)
        m, Nc = 3, self.Nc
        self._Tc = np.kron(np.tril(np.ones((Nc, Nc))), np.eye(m))  # u_i = u_prev + Tc dU
        self.history: list[float] = []      # cost after each iteration (entry 0: start)
        self.armijo_ok: list[bool] = []
        self.iterations = 0
        self.time_us = 0.0
        self._plan = np.zeros(Nc * m)

    # -- model --------------------------------------------------------------------------------
    def step(self, xi: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """One RK4 step of :func:`attitude_flow` over Ts with tau held."""
        h, I = self.Ts, self.I
        k1 = attitude_flow(xi, tau, I)
        k2 = attitude_flow(xi + 0.5 * h * k1, tau, I)
        k3 = attitude_flow(xi + 0.5 * h * k2, tau, I)
        k4 = attitude_flow(xi + h * k3, tau, I)
        return xi + (h / 6.0) * (k1 + 2 * (k2 + k3) + k4)

    def _inputs(self, u_prev, dU):
        U = u_prev + (self._Tc @ dU).reshape(self.Nc, 3)
        return [U[min(i, self.Nc - 1)] for i in range(self.Np)]

    def residuals(self, x0, u_prev, dU) -> np.ndarray:
        xs, x = [], x0
        for u in self._inputs(u_prev, dU):
            x = self.step(x, u)
            xs.append(self.Qh @ x)
        return np.concatenate(xs + [(self.Rh @ dU.reshape(self.Nc, 3).T).T.ravel()])

    def cost(self, x0, u_prev, dU) -> float:
        """f = ||r||^2, the MPC cost of the plan ``dU``."""
        r = self.residuals(x0, u_prev, dU)
        return float(r @ r)

    def jacobian(self, x0, u_prev, dU) -> np.ndarray:
        """dr/d(dU) by chaining the one-step Jacobians (central differences of F)."""
        n, m, Nc = 6, 3, self.Nc
        S = np.zeros((n, Nc * m))  # d x_i / d dU
        rows: list[np.ndarray] = []
        x = x0
        eps = 1e-6
        for i, u in enumerate(self._inputs(u_prev, dU)):
            Ai, Bi = np.zeros((n, n)), np.zeros((n, m))
            for j in range(n):
                d = np.zeros(n)
                d[j] = eps
                Ai[:, j] = (self.step(x + d, u) - self.step(x - d, u)) / (2 * eps)
            for j in range(m):
                d = np.zeros(m)
                d[j] = eps
                Bi[:, j] = (self.step(x, u + d) - self.step(x, u - d)) / (2 * eps)
            Ti = self._Tc[min(i, Nc - 1) * m:(min(i, Nc - 1) + 1) * m]
            S = Ai @ S + Bi @ Ti
            rows.append(self.Qh @ S)
            x = self.step(x, u)
        rows.append(np.kron(np.eye(Nc), self.Rh))
        return np.vstack(rows)

    # -- solve --------------------------------------------------------------------------------
    def solve(self, x0, u_prev) -> np.ndarray:
        """Gauss-Newton iterations from the shifted previous plan; returns u_k."""
        import daqp

        t0 = time.perf_counter()
        x0 = as_array("x", x0, (6,))
        u_prev = as_array("u_prev", u_prev, (3,))
        Nc, m = self.Nc, 3
        du_lo, du_hi = np.tile(self.du_min, Nc), np.tile(self.du_max, Nc)
        u_lo = np.tile(self.u_min, Nc) - np.tile(u_prev, Nc)
        u_hi = np.tile(self.u_max, Nc) - np.tile(u_prev, Nc)
        dU = np.concatenate([self._plan[m:], np.zeros(m)])
        # Project the warm start into the bounds (zeros are always feasible if u_prev is).
        dU = np.clip(dU, du_lo, du_hi)
        if np.any(self._Tc @ dU < u_lo - 1e-12) or np.any(self._Tc @ dU > u_hi + 1e-12):
            dU = np.zeros(Nc * m)
        r = self.residuals(x0, u_prev, dU)
        f = float(r @ r)
        self.history, self.armijo_ok = [f], []
        for _ in range(self.max_iter):
            J = self.jacobian(x0, u_prev, dU)
            g = 2.0 * J.T @ r
            H = 2.0 * J.T @ J + 1e-10 * np.eye(J.shape[1])
            lo = np.concatenate([du_lo - dU, u_lo - self._Tc @ dU])
            hi = np.concatenate([du_hi - dU, u_hi - self._Tc @ dU])
            p, _, flag, _ = daqp.solve(H, g, self._Tc, hi, lo)
            if flag <= 0:
                break
            slope = float(g @ p)
            if slope >= 0:
                break  # no descent left: converged
            a = 1.0 if self.alpha is None else self.alpha
            while True:
                trial = dU + a * p
                rt = self.residuals(x0, u_prev, trial)
                ft = float(rt @ rt)
                ok = ft <= f + self.c1 * a * slope
                if ok or self.alpha is not None or a < 1e-8:
                    break
                a *= 0.5
            self.armijo_ok.append(bool(ok))
            if ft > f:
                break  # a fixed step that does not descend: stop here
            dU, r, f_old, f = trial, rt, f, ft
            self.history.append(f)
            if f_old - f <= self.tol * max(1.0, f_old):
                break
        self.iterations = len(self.history) - 1
        self._plan = dU
        self.time_us = 1e6 * (time.perf_counter() - t0)
        return u_prev + dU[:m]
