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

:meth:`GaussNewtonMPC.solve_rows` is the same iteration for k agents at once (numpy,
vectorised over the agents): one RK4 pass over the horizon for all of them, the
Jacobian from the exact forward sensitivities of that RK4 pass (the one-step Jacobians
of every step and agent in one vectorised pass, chained by batched products), the QP
step as the batched unconstrained Gauss-Newton step wherever it keeps the plan inside
both boxes (then it is the QP's solution) and DAQP, as :meth:`~GaussNewtonMPC.solve`
calls it, on the rows where it does not; each row stops by the same rules as
:meth:`~GaussNewtonMPC.solve`. :class:`NMPCController` is the fleet block that calls it.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.validate import as_array, in_range, positive_float, positive_int
from hycosim.components.control.blocks import ControllerBlock
from hycosim.components.control.groups import designs_of
from hycosim.components.control.mpc import FALLBACK, OPTIMAL, UNCONSTRAINED

__all__ = ["GaussNewtonMPC", "NMPCController", "RICCATI_NC", "Rows", "STACK_ROWS",
           "attitude_flow"]

#: :meth:`GaussNewtonMPC.solve_rows` takes the unconstrained step from the normal equations
#: of the condensed Jacobian up to this control horizon and from the Riccati recursion
#: above it (the first costs O(Np Nc^2) per row, the second O(Np); measured equal at
#: Nc = 9, Np = 37 in studies/benchmarks/nmpc_cost.py's rows; they agree to 1e-12).
RICCATI_NC = 9
#: :class:`NMPCController` solves its tuning groups in one call (:meth:`GaussNewtonMPC.
#: stacked`) while they hold fewer than this many rows each on average, else group by
#: group. Measured on regime (a)'s ten MPC frontier points (Np 18-60, Nc 1-9, cap 1, 1 s
#: of flight, one process, load average 3.4): groups of 4 rows (one seed) cost 1174 us of
#: CPU per agent-step apart and 523 stacked; groups of 48 (twelve seeds), 179 apart and
#: 304 stacked.
STACK_ROWS = 16


def attitude_flow(xi: np.ndarray, tau: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """d/dt [e, e'] of the attitude error with the gyroscopic terms of (15)-(17)."""
    Ix, Iy, Iz = inertia
    p, q, r = xi[3], xi[4], xi[5]
    return np.array([p, q, r, (tau[0] + (Iy - Iz) * q * r) / Ix,
                     (tau[1] + (Iz - Ix) * p * r) / Iy, (tau[2] + (Ix - Iy) * q * p) / Iz])


@dataclass(frozen=True)
class Rows:
    """Per-row problem data of :meth:`GaussNewtonMPC.solve_rows`: every row's weights and
    horizons, so that one call serves the agents of several designs (tuning groups,
    :meth:`GaussNewtonMPC.stacked`) on the longest horizons among them. A row of a shorter
    prediction horizon weighs the steps beyond it by 0 (``w``), one of a shorter control
    horizon keeps its increments beyond it at 0 (``nc``): its problem is its own.

    Attributes
    ----------
    Qh, Rh : arrays (k, 6, 6), (k, 3, 3)
        The residuals' weights (Cholesky factors of Q and R).
    w : array (k, Np)
        1 on the steps of each row's prediction horizon, 0 beyond.
    nc : array (k,) of int
        Each row's control horizon.
    max_iter : array (k,) of int
        Each row's iteration cap.
    """

    Qh: np.ndarray
    Rh: np.ndarray
    w: np.ndarray
    nc: np.ndarray
    max_iter: np.ndarray

    def take(self, idx) -> Rows:
        """The rows ``idx`` (a slice or an index array)."""
        return Rows(self.Qh[idx], self.Rh[idx], self.w[idx], self.nc[idx], self.max_iter[idx])

    def pinned(self, Nc: int) -> bool:
        """Whether some row's control horizon is shorter than the design's ``Nc`` (its
        later increments are pinned at 0). Against the design's, not the rows' longest:
        rows of one short horizon alone (a subset call, or the long rows stopped) still
        have increments to pin."""
        return bool((self.nc < Nc).any())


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
        Stop when the relative cost decrease is below ``tol``, or when the step's
        directional derivative ``-g'p`` (the first-order decrease it offers) is: below
        it the Armijo test compares rounding noise and would backtrack for nothing.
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
        Ix, Iy, Iz = self.I
        self._gyro = np.array([Iy - Iz, Iz - Ix, Ix - Iy])  # the flow's gyroscopic factors
        self._Rblk = np.kron(np.eye(Nc), self.Rh)  # the residuals' rows of dU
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
            if slope >= 0 or -slope <= self.tol * max(1.0, f):
                break  # no descent left beyond tol (a line search would chase rounding)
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

    # -- the batched form ---------------------------------------------------------------------
    def copy(self) -> GaussNewtonMPC:
        """A design of the same problem with its own last-solve record (tuning groups)."""
        out = copy.copy(self)
        out.history, out.armijo_ok, out._plan = [], [], np.zeros(self.Nc * 3)
        return out

    def rows(self, k: int) -> Rows:
        """This design's problem for ``k`` rows (:class:`Rows`)."""
        return Rows(np.broadcast_to(self.Qh, (k, 6, 6)), np.broadcast_to(self.Rh, (k, 3, 3)),
                    np.ones((k, self.Np)), np.full(k, self.Nc), np.full(k, self.max_iter))

    def same_iteration(self, other: GaussNewtonMPC) -> bool:
        """Whether ``other`` has this model, bounds and iteration (step rule, ``c1``,
        ``tol``): then one :meth:`stacked` call can serve both (weights, horizons and
        iteration caps may differ)."""
        same = [np.array_equal(getattr(self, a), getattr(other, a))
                for a in ("I", "u_min", "u_max", "du_min", "du_max")]
        return all(same) and (self.Ts, self.alpha, self.c1, self.tol) == \
            (other.Ts, other.alpha, other.c1, other.tol)

    @classmethod
    def stacked(cls, designs: Sequence[GaussNewtonMPC], sizes: Sequence[int]
                ) -> tuple[GaussNewtonMPC, Rows]:
        """One design on the longest horizons of ``designs`` (which must share their
        iteration, :meth:`same_iteration`) and the :class:`Rows` of ``sizes[g]`` rows of
        each ``designs[g]`` in turn: its :meth:`solve_rows` gives each row what its own
        design's would (to rounding)."""
        first = designs[0]
        if not all(first.same_iteration(d) for d in designs[1:]):
            raise ParameterError("`designs` must share their inertia, Ts, bounds, alpha, c1 "
                                 "and tol to be stacked; they differ.")
        Np, Nc = max(d.Np for d in designs), max(d.Nc for d in designs)
        pad = GaussNewtonMPC(first.I, first.Ts, Np, Nc, first.Qh.T @ first.Qh,
                             first.Rh.T @ first.Rh, first.u_min, first.u_max, first.du_min,
                             first.du_max, alpha=first.alpha, c1=first.c1,
                             max_iter=max(d.max_iter for d in designs), tol=first.tol)
        parts = [d.rows(n) for d, n in zip(designs, sizes, strict=True)]
        w = np.zeros((sum(sizes), Np))
        at = 0
        for d, n in zip(designs, sizes, strict=True):
            w[at:at + n, :d.Np] = 1.0
            at += n
        return pad, Rows(np.concatenate([p.Qh for p in parts]),
                         np.concatenate([p.Rh for p in parts]), w,
                         np.concatenate([p.nc for p in parts]),
                         np.concatenate([p.max_iter for p in parts]))

    def _plan_inputs(self, U_prev: np.ndarray, dU: np.ndarray) -> np.ndarray:
        """The inputs (k, Np, 3) of plans ``dU`` (k, Nc*3): held after Nc."""
        Uc = U_prev[:, None, :] + np.cumsum(dU.reshape(len(dU), self.Nc, 3), axis=1)
        return Uc[:, np.minimum(np.arange(self.Np), self.Nc - 1)]

    def _rollout(self, X0: np.ndarray, U_prev: np.ndarray, dU: np.ndarray, W: Rows):
        """The residuals (k, nr) of plans ``dU`` (k, Nc*3) from ``X0`` (k, 6) under the
        rows' weights ``W``, their costs (k,) and the rates of the RK4 stages of every
        step, (4, k, Np, 3): what the Jacobian linearises about (the flow's derivative
        depends on the rates alone).

        The RK4 step of :meth:`step`, written on the rates: a stage's angle slope is its
        rate, so the angles follow from the stage rates."""
        h, Np = self.Ts, self.Np
        Ua = self._plan_inputs(U_prev, dU) / self.I     # the torques' accelerations
        cI = self._gyro / self.I
        k = len(X0)
        V = np.empty((4, k, Np, 3))
        xs = np.empty((k, Np, 6))
        e, v = X0[:, :3], X0[:, 3:]
        for i in range(Np):
            u = Ua[:, i]
            V[0, :, i] = v
            a1 = u + cI * v[:, [1, 2, 0]] * v[:, [2, 0, 1]]
            V[1, :, i] = v2 = v + 0.5 * h * a1
            a2 = u + cI * v2[:, [1, 2, 0]] * v2[:, [2, 0, 1]]
            V[2, :, i] = v3 = v + 0.5 * h * a2
            a3 = u + cI * v3[:, [1, 2, 0]] * v3[:, [2, 0, 1]]
            V[3, :, i] = v4 = v + h * a3
            a4 = u + cI * v4[:, [1, 2, 0]] * v4[:, [2, 0, 1]]
            e = e + (h / 6.0) * (v + 2 * (v2 + v3) + v4)
            v = v + (h / 6.0) * (a1 + 2 * (a2 + a3) + a4)
            xs[:, i, :3], xs[:, i, 3:] = e, v
        rx = np.einsum("kij,ktj->kti", W.Qh, xs) * W.w[:, :, None]
        ru = np.einsum("kij,ktj->kti", W.Rh, dU.reshape(k, self.Nc, 3))
        r = np.concatenate([rx.reshape(k, -1), ru.reshape(k, -1)], axis=1)
        return r, np.einsum("ij,ij->i", r, r), V

    def _gyro_jacobians(self, R: np.ndarray) -> np.ndarray:
        """d(rate flow)/d(rates) at the rates ``R`` (..., 3): (..., 3, 3); the flow's
        Jacobian in x is ``[[0, I], [0, this]]`` and in u ``[[0], [diag(1 / I)]]``."""
        I, c = self.I, self._gyro
        p, q, r = R[..., 0], R[..., 1], R[..., 2]
        G = np.zeros(R.shape[:-1] + (3, 3))
        G[..., 0, 1], G[..., 0, 2] = c[0] * r / I[0], c[0] * q / I[0]
        G[..., 1, 0], G[..., 1, 2] = c[1] * r / I[1], c[1] * p / I[1]
        G[..., 2, 0], G[..., 2, 1] = c[2] * q / I[2], c[2] * p / I[2]
        return G

    def _step_jacobians(self, stages: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The exact derivatives ``A_i = dx_{i+1}/dx_i`` (k, Np, 6, 6) and ``B_i =
        dx_{i+1}/du_i`` (k, Np, 6, 3) of every RK4 step of the rollout whose stages are
        ``stages``, all at once: ``k1 = f(x)``, ``k2 = f(x + h/2 k1)``, ... differentiated
        through. Every stage's derivative in x has the flow's form ``[[0, X], [0, Y]]``
        and in u ``[[a], [b]]`` (3 x 3 blocks), so only those blocks are multiplied."""
        h = self.Ts
        G = self._gyro_jacobians(stages)       # (4, k, Np, 3, 3) at the stages' rates
        eye = np.eye(3)
        Iinv = np.diag(1.0 / self.I)
        X1, Y1 = eye, G[0]
        a2 = 0.5 * h * Iinv
        X2 = eye + 0.5 * h * Y1
        Y2 = G[1] @ X2
        b2 = G[1] * np.diag(a2) + Iinv      # (a2 is diagonal)
        X3, a3 = eye + 0.5 * h * Y2, 0.5 * h * b2
        Y3b3 = G[2] @ np.concatenate([X3, a3], axis=-1)  # one product for both blocks
        Y3, b3 = Y3b3[..., :3], Y3b3[..., 3:] + Iinv
        X4, a4 = eye + h * Y3, h * b3
        Y4b4 = G[3] @ np.concatenate([X4, a4], axis=-1)
        Y4, b4 = Y4b4[..., :3], Y4b4[..., 3:] + Iinv
        shape = stages.shape[1:3]
        A = np.zeros(shape + (6, 6))
        A[..., :3, :3] = eye
        A[..., :3, 3:] = (h / 6.0) * (X1 + 2 * (X2 + X3) + X4)
        A[..., 3:, 3:] = eye + (h / 6.0) * (Y1 + 2 * (Y2 + Y3) + Y4)
        B = np.empty(shape + (6, 3))
        B[..., :3, :] = (h / 6.0) * (2 * (a2 + a3) + a4)
        B[..., 3:, :] = (h / 6.0) * (Iinv + 2 * (b2 + b3) + b4)
        return A, B

    def _jacobians(self, stages: np.ndarray, W: Rows) -> np.ndarray:
        """dr/d(dU) (k, nr, Nc*3) of the rollout whose RK4 stages are ``stages`` (rows
        ``W``): the one-step derivatives (:meth:`_step_jacobians`) chained as forward
        sensitivities ``S_{i+1} = A_i S_i + B_i T_i``."""
        Np, Nc, m = self.Np, self.Nc, 3
        A, B = self._step_jacobians(stages)
        k = stages.shape[1]
        J = np.zeros((k, Np * 6 + Nc * m, Nc * m))
        S = np.zeros((k, 6, Nc * m))
        S4 = S.reshape(k, 6, Nc, m)
        Qh = W.Qh
        diag = not np.any(Qh - np.einsum("kii->ki", Qh)[:, :, None] * np.eye(6))
        scale = np.einsum("kii->ki", Qh)[:, None, :] * W.w[:, :, None] if diag else None
        for i in range(Np):
            j = min(i, Nc - 1)
            np.matmul(A[:, i], S, out=S)  # (in place: numpy buffers an overlapping output)
            # u_i = u_prev + dU_0 + .. + dU_j: the first j + 1 blocks of columns
            S4[:, :, :j + 1] += B[:, i][:, :, None, :]
            if scale is not None:  # a diagonal Q (the study's): a scaling
                J[:, 6 * i:6 * (i + 1)] = S * scale[:, i, :, None]
            else:
                J[:, 6 * i:6 * (i + 1)] = (Qh @ S) * W.w[:, i, None, None]
        for j in range(Nc):
            J[:, Np * 6 + m * j:Np * 6 + m * (j + 1), m * j:m * (j + 1)] = W.Rh
        return J

    def _normal_equations(self, stages: np.ndarray, r: np.ndarray, reg: np.ndarray,
                          W: Rows) -> tuple[np.ndarray, np.ndarray]:
        """The gradients ``g = 2 J'r`` (k, Nc*3) and Gauss-Newton Hessians ``2 J'J +
        reg`` (k, Nc*3, Nc*3) of :meth:`solve`'s QP, from :meth:`_jacobians`; a row's
        increments beyond its control horizon pinned at 0 (unit rows of H, g = 0)."""
        J = self._jacobians(stages, W)
        Jt = J.transpose(0, 2, 1)
        g, H = 2.0 * (Jt @ r[..., None])[..., 0], 2.0 * (Jt @ J) + reg
        if W.pinned(self.Nc):
            free = np.arange(self.Nc * 3)[None, :] < 3 * W.nc[:, None]
            H = np.where(free[:, :, None] & free[:, None, :], H, 0.0)
            H[~free] += np.eye(self.Nc * 3)[np.nonzero(~free)[1]]
            g = np.where(free, g, 0.0)
        return g, H

    def _gn_steps(self, stages: np.ndarray, r: np.ndarray, W: Rows
                  ) -> tuple[np.ndarray, np.ndarray]:
        """The unconstrained Gauss-Newton steps ``p = argmin ||r + J p||^2`` (k, Nc*3) of
        the rollouts whose stages and residuals are ``stages``, ``r``, and their slopes
        ``g'p = -2 ||J p||^2`` (k,) (``g = 2 J'r``; at the minimiser ``J'J p = -J'r``).

        By the Riccati recursion of the linearised problem (the time-varying ``A_i``,
        ``B_i`` of :meth:`_step_jacobians`; the state augmented by the previous input,
        the decision the increment, none after Nc), which is the normal equations'
        solution without forming ``J'J``: O(Np) small products per row instead of
        O(Np Nc^2)."""
        Np, Nc, m = self.Np, self.Nc, 3
        A, B = self._step_jacobians(stages)
        k = len(r)
        rx = r[:, :Np * 6].reshape(k, Np, 6)
        ru = r[:, Np * 6:].reshape(k, Nc, m)
        Qh, Rh = W.Qh, W.Rh
        QhT = Qh.transpose(0, 2, 1)
        Q, R = QhT @ Qh, Rh.transpose(0, 2, 1) @ Rh
        Rhr = np.einsum("kij,kti->ktj", Rh, ru)           # Rh' r_u per step: R dU_i
        # the augmented model z = [dx, du_prev]: z+ = Ab z + Bb p
        Ab = np.zeros((k, Np, 9, 9))
        Ab[:, :, :6, :6], Ab[:, :, :6, 6:] = A, B
        Ab[:, :, 6:, 6:] = np.eye(3)
        Bb = np.zeros((k, Np, 9, m))
        Bb[:, :, :6], Bb[:, :, 6:] = B, np.eye(3)
        AbT, BbT = Ab.transpose(0, 1, 3, 2), Bb.transpose(0, 1, 3, 2)
        P = np.zeros((k, 9, 9))
        q = np.zeros((k, 9))
        wq = W.w[:, :, None, None] * Q[:, None]          # each step's state weight
        qx = np.einsum("kij,kti->ktj", Qh, rx)             # Qh' r_x per step
        P[:, :6, :6] = wq[:, Np - 1]
        q[:, :6] = qx[:, Np - 1]
        Ks = np.zeros((k, Nc, m, 9))
        ks = np.zeros((k, Nc, m))
        for i in range(Np - 1, -1, -1):
            PA = P @ Ab[:, i]
            held_P = AbT[:, i] @ PA
            held_q = (AbT[:, i] @ q[..., None])[..., 0]
            decide = i < W.nc
            if not decide.any():  # the input held: nothing to decide
                P, q = held_P, held_q
            else:
                PB = P @ Bb[:, i]
                M = R + BbT[:, i] @ PB
                G = PB.transpose(0, 2, 1) @ Ab[:, i]             # Bb'P Ab
                hv = (BbT[:, i] @ q[..., None])[..., 0] + Rhr[:, i]
                sol = -np.linalg.solve(M, np.concatenate([G, hv[..., None]], axis=2))
                sol[~decide] = 0.0  # (rows past their control horizon: held)
                Ks[:, i], ks[:, i] = sol[..., :9], sol[..., 9]
                Gt = G.transpose(0, 2, 1)
                P = held_P + Gt @ Ks[:, i]
                q = held_q + (Gt @ ks[:, i, :, None])[..., 0]
            if i >= 1:  # the cost of x_i (the residuals start at x_1)
                P[:, :6, :6] += wq[:, i - 1]
                q[:, :6] += qx[:, i - 1]
        p = np.empty((k, Nc, m))
        z = np.zeros((k, 9))
        jp2 = np.zeros(k)
        for i in range(Np):
            if i < Nc:
                p[:, i] = (Ks[:, i] @ z[..., None])[..., 0] + ks[:, i]
                z = (Ab[:, i] @ z[..., None])[..., 0] + (Bb[:, i] @ p[:, i, :, None])[..., 0]
            else:
                z = (Ab[:, i] @ z[..., None])[..., 0]
            e = np.einsum("kij,kj->ki", Qh, z[:, :6])
            jp2 += W.w[:, i] * np.einsum("ij,ij->i", e, e)
        e = np.einsum("kij,ktj->kti", Rh, p)
        jp2 += np.einsum("ijk,ijk->i", e, e)
        return p.reshape(k, Nc * m), -2.0 * jp2

    def solve_rows(self, X0: np.ndarray, U_prev: np.ndarray, plans: np.ndarray,
                   W: Rows | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`solve` for k agents at once: no validation (a block's hot path).

        Parameters
        ----------
        X0 : array (k, 6)
            The attitude errors.
        U_prev : array (k, 3)
            The inputs applied before.
        plans : array (k, Nc*3)
            Each row's previous plan (its warm start, shifted); overwritten with the new.
        W : Rows, optional
            Each row's weights and horizons (:meth:`stacked`); default this design's.

        Returns
        -------
        U : array (k, 3)
            The inputs u_k.
        status : array (k,) of int8
            :data:`~components.control.mpc.UNCONSTRAINED` where every step was the
            unconstrained Gauss-Newton step, :data:`~components.control.mpc.OPTIMAL` where
            a QP with an active bound was solved, :data:`~components.control.mpc.FALLBACK`
            where the QP solver failed (the row keeps the plan it had reached).
        iterations : array (k,) of int
            Accepted Gauss-Newton steps per row (:attr:`iterations` of :meth:`solve`).
        """
        import daqp

        k, m, Nc = len(X0), 3, self.Nc
        nd = Nc * m
        du_lo, du_hi = np.tile(self.du_min, Nc), np.tile(self.du_max, Nc)
        u_lo = np.tile(self.u_min, Nc) - np.tile(U_prev, (1, Nc))
        u_hi = np.tile(self.u_max, Nc) - np.tile(U_prev, (1, Nc))
        dU = np.concatenate([plans[:, m:], np.zeros((k, m))], axis=1)
        dU = np.clip(dU, du_lo, du_hi)
        cum = dU @ self._Tc.T
        out = ((cum < u_lo - 1e-12) | (cum > u_hi + 1e-12)).any(axis=1)
        dU[out] = 0.0
        W = self.rows(k) if W is None else W
        r, f, stages = self._rollout(X0, U_prev, dU, W)
        status = np.full(k, UNCONSTRAINED, dtype=np.int8)
        iters = np.zeros(k, dtype=np.int64)
        live = np.ones(k, dtype=bool)
        reg = 1e-10 * np.eye(nd)
        for n_pass in range(self.max_iter):
            live &= W.max_iter > n_pass  # (each row's own cap)
            rows = np.flatnonzero(live)
            if not len(rows):
                break
            if self.Nc <= RICCATI_NC:  # the normal equations of the condensed J
                Wr = W.take(rows)
                g, H = self._normal_equations(stages[:, rows], r[rows], reg, Wr)
                p = -np.linalg.solve(H, g[..., None])[..., 0]
                slope = np.einsum("ij,ij->i", g, p)
            else:  # long control horizons: the Riccati recursion, no J'J
                Wr = W.take(rows)
                p, slope = self._gn_steps(stages[:, rows], r[rows], Wr)
            d, c = dU[rows], cum[rows]
            step = d + p
            cs = c + p @ self._Tc.T
            inside = ((step >= du_lo) & (step <= du_hi)).all(axis=1) \
                & ((cs >= u_lo[rows]) & (cs <= u_hi[rows])).all(axis=1)
            stop = np.zeros(len(rows), dtype=bool)
            out = np.flatnonzero(~inside)
            if len(out) and self.Nc <= RICCATI_NC:
                g, H = g[out], H[out]
            elif len(out):  # the QP, as solve() calls it, on the condensed J of these rows
                g, H = self._normal_equations(stages[:, rows[out]], r[rows[out]], reg,
                                              Wr.take(out))
            for n, j in enumerate(out.tolist()):
                i = rows[j]
                q = 3 * int(W.nc[i])  # the row's own problem: its control horizon's
                lo = np.concatenate([du_lo[:q] - d[j, :q], u_lo[i, :q] - c[j, :q]])
                hi = np.concatenate([du_hi[:q] - d[j, :q], u_hi[i, :q] - c[j, :q]])
                pq, _, flag, _ = daqp.solve(np.ascontiguousarray(H[n, :q, :q]),
                                            np.ascontiguousarray(g[n, :q]),
                                            np.ascontiguousarray(self._Tc[:q, :q]), hi, lo)
                if flag <= 0:
                    stop[j] = True
                    status[i] = FALLBACK
                    continue
                p[j] = 0.0
                p[j, :q] = pq
                slope[j] = float(g[n, :q] @ pq)
                status[i] = max(status[i], OPTIMAL)
            stop |= (slope >= 0) | (-slope <= self.tol * np.maximum(1.0, f[rows]))
            go = np.flatnonzero(~stop)
            live[rows[stop]] = False
            if not len(go):
                break
            rows, p, slope = rows[go], p[go], slope[go]
            a = np.full(len(rows), 1.0 if self.alpha is None else self.alpha)
            trial = np.empty((len(rows), nd))
            rt = np.empty((len(rows), r.shape[1]))
            ft = np.empty(len(rows))
            st = np.empty((4, len(rows)) + stages.shape[2:])  # (the stages' rates)
            todo = np.arange(len(rows))
            while len(todo):  # backtracking, each row from its own step length
                rr = rows[todo]
                trial[todo] = dU[rr] + a[todo, None] * p[todo]
                rt[todo], ft[todo], st[:, todo] = self._rollout(X0[rr], U_prev[rr],
                                                                 trial[todo], W.take(rr))
                ok = ft[todo] <= f[rr] + self.c1 * a[todo] * slope[todo]
                done = ok | (self.alpha is not None) | (a[todo] < 1e-8)
                todo = todo[~done]
                a[todo] *= 0.5
            worse = ft > f[rows]  # a fixed step that does not descend: stop here
            live[rows[worse]] = False
            acc = np.flatnonzero(~worse)
            ra = rows[acc]
            f_old = f[ra]
            dU[ra], r[ra], f[ra], stages[:, ra] = trial[acc], rt[acc], ft[acc], st[:, acc]
            cum[ra] = dU[ra] @ self._Tc.T
            iters[ra] += 1
            live[ra[f_old - f[ra] <= self.tol * np.maximum(1.0, f_old)]] = False
        plans[:] = dU
        return U_prev + dU[:, :m], status, iters


class NMPCController(ControllerBlock):
    """The Gauss-Newton NMPC as a block, one agent or a fleet: ``u = NMPC(x, u_prev)``.

    Every call solves the problems of all the instances it serves at once
    (:meth:`GaussNewtonMPC.solve_rows`), each warm-started from its own shifted plan.

    Parameters
    ----------
    name : str
    nmpc : GaussNewtonMPC or sequence of GaussNewtonMPC
        The design, or one per tuning group (with ``groups``; the designs must share the
        inertia and the sample time).
    instances, period, u0 :
        As :class:`~components.control.blocks.ControllerBlock`; ``u0`` must lie inside the
        torque bounds.
    groups : sequence of int, optional
        The instances of each design, in order
        (:class:`~components.control.groups.TuningGroups`).

    Attributes
    ----------
    iterations : array (N,) of int
        Accepted Gauss-Newton steps per instance, summed over its solves since
        :meth:`initialize` (the solves are ``counts.sum(axis=1)``).
    """

    def __init__(self, name: str, nmpc: GaussNewtonMPC | Sequence[GaussNewtonMPC], *,
                 instances: int | None = None, period: float | None = None, u0=None,
                 groups: Sequence[int] | None = None):
        designs, tg = designs_of(nmpc, GaussNewtonMPC, "nmpc", groups, instances)
        first: GaussNewtonMPC = designs[0]
        for d in designs[1:]:
            if not (np.array_equal(d.I, first.I) and d.Ts == first.Ts):
                raise ParameterError(f"`nmpc`: the tuning groups' designs must share the "
                                     f"inertia {first.I.tolist()} and Ts = {first.Ts!r}; got "
                                     f"{d.I.tolist()} and Ts = {d.Ts!r}.")
        super().__init__(name, 6, 3, instances=instances, period=period, u0=u0)
        for d in designs:
            if np.any(self.u0 < d.u_min) or np.any(self.u0 > d.u_max):
                raise ParameterError(f"`u0` must lie inside [u_min, u_max] = "
                                     f"[{d.u_min.tolist()}, {d.u_max.tolist()}]; got "
                                     f"{self.u0.tolist()}.")
        self.nmpc = first
        self.designs, self.groups = designs, tg
        self._check_period()
        self.plans = np.zeros((self.N, max(d.Nc * 3 for d in designs)))
        self.iterations = np.zeros(self.N, dtype=np.int64)
        # small tuning groups that share the iteration: one call for all of them (a
        # call's cost is then mostly per call), on the longest horizons, each row its
        # own problem; large groups pay more for the padding than for their own calls
        self._stack = None
        if tg is not None and self.N < STACK_ROWS * len(tg) \
                and all(first.same_iteration(d) for d in designs[1:]):
            self._stack = GaussNewtonMPC.stacked(designs, tg.sizes)

    @property
    def design_period(self) -> float | None:
        return self.nmpc.Ts

    def initialize(self, t0: float) -> None:
        super().initialize(t0)
        self.plans[:] = 0.0
        self.iterations[:] = 0

    def _control(self, t: float, idx) -> np.ndarray:
        X, Up = self.rows("x")[idx], self.u_prev[idx]
        if self._stack is not None:
            gn, W = self._stack
            plans = self.plans[idx]
            U, status, it = gn.solve_rows(X, Up, plans, W.take(idx))
            self.plans[idx] = plans
            self._note(t, idx, status, it)
            return U
        U = np.empty((len(X), 3))
        for gn, pos, inst in self.parts(idx):
            nd = gn.Nc * 3
            plans = self.plans[inst, :nd]
            U[pos], status, it = gn.solve_rows(X[pos], Up[pos], plans)
            self.plans[inst, :nd] = plans
            self._note(t, inst, status, it)
        return U

    def _note(self, t: float, idx, status: np.ndarray, it: np.ndarray) -> None:
        """Count the solves of instances ``idx`` and log their fallbacks."""
        self.iterations[self._rows[idx]] += it
        self._count(idx, status)
        if (status == FALLBACK).any():
            self._log(t, self._rows[idx][status == FALLBACK], "solver failure")

    def _solver_state(self):
        return self.plans.copy(), self.iterations.copy()

    def _set_solver_state(self, state) -> None:
        self.plans[:], self.iterations[:] = state

