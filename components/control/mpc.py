"""Linear MPC with hard bounds on the input and its rate (D4; eqs. 34-42).

For ``x+ = A x + B u``, Np >= Nc >= 1, the problem is::

    min  sum_{i=1..Np} x_{k+i}' Q x_{k+i} (+ x_{k+Np}' P x_{k+Np})
         + sum_{i=0..Nc-1} du_{k+i}' R du_{k+i}
    s.t. u_min <= u_{k+i} <= u_max,  du_min <= du_{k+i} <= du_max,  i = 0..Nc-1,

with ``du_{k+i} = u_{k+i} - u_{k+i-1}`` and the input held after Nc
(``u_{k+i} = u_{k+Nc-1}`` for i >= Nc; it meets the same bounds because it
is the last free input). It is condensed once into a dense QP in
``dU = [du_k .. du_{k+Nc-1}]``: ``min 1/2 dU' H dU + (F_x x + F_u u_prev)' dU``.
For a linear model with quadratic cost Gauss-Newton is exact in one
iteration, so this QP *is* the Gauss-Newton step of the paper. The
unconstrained minimiser is tried first; the QP solver runs only when it
violates a bound. A failed solve falls back to the shifted previous plan.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from automaton.exceptions import ParameterError, ShapeError
from automaton.validate import as_array, positive_int

__all__ = ["LinearMPC", "SolveStats", "QP_BACKENDS"]


@dataclass
class SolveStats:
    """Statistics of the last :meth:`LinearMPC.solve`."""

    status: str = "none"       #: 'unconstrained', 'optimal', 'fallback'
    iterations: int = 0        #: QP active-set iterations (0 on the fast path)
    active: int = 0            #: number of bounds active at the solution
    time_us: float = 0.0       #: wall time of the solve, microseconds


class _DAQP:
    """DAQP's reusable model: set up once, update the linear term and bounds."""

    name = "daqp"

    def __init__(self, H, A_con):
        import daqp

        self.model = daqp.Model()
        self.H, self.A = np.ascontiguousarray(H), np.ascontiguousarray(A_con)
        self.ready = False

    def solve(self, f, lo, hi):
        if not self.ready:
            flag, _ = self.model.setup(self.H, f, self.A, hi, lo)
            self.ready = flag >= 0
        else:
            self.model.update(f=f, bupper=hi, blower=lo)
        x, _, flag, info = self.model.solve()
        return (x if flag > 0 else None), int(info["iterations"]), info["lam"]


class _QuadProg:
    """Goldfarb-Idnani dual active set (quadprog), no warm start."""

    name = "quadprog"

    def __init__(self, H, A_con):
        try:
            import quadprog
        except ImportError:  # pragma: no cover - environment
            raise ParameterError("the 'quadprog' backend needs quadprog: pip install quadprog"
                                 ) from None
        self._qp = quadprog.solve_qp
        n = H.shape[0]
        self.H = H
        self.C = np.vstack([np.eye(n), A_con, -np.eye(n), -A_con]).T.copy()

    def solve(self, f, lo, hi):
        b = np.concatenate([lo, -hi])
        try:
            x, _, _, it, lam, _ = self._qp(self.H, -f, self.C, b, 0)
        except ValueError:
            return None, 0, None
        return x, int(it[0]), lam


QP_BACKENDS = {"daqp": _DAQP, "quadprog": _QuadProg}


class LinearMPC:
    """Condensed linear MPC with hard bounds on u and du (see module docstring).

    Parameters
    ----------
    A (n, n), B (n, m) : arrays
    Np, Nc : int
        Prediction and control horizons, ``Np >= Nc >= 1``.
    Q (n, n) PSD, R (m, m) PD : arrays
        Weights on the state and on du.
    u_min, u_max, du_min, du_max : arrays (m,)
        Bounds; ``du_min <= 0 <= du_max`` so holding the input is allowed.
    P (n, n) : array, optional
        Terminal weight added at x_{k+Np}.
    solver : {'daqp', 'quadprog'}
    """

    def __init__(self, A, B, Np: int, Nc: int, Q, R, u_min, u_max, du_min, du_max, P=None, *,
                 solver: str = "daqp"):
        A = as_array("A", A)
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ShapeError(f"`A` must be square (n, n); got shape {A.shape}.")
        n = A.shape[0]
        B = as_array("B", B)
        if B.ndim != 2 or B.shape[0] != n:
            raise ShapeError(f"`B` must have shape ({n}, m); got shape {B.shape}.")
        m = B.shape[1]
        self.Np, self.Nc = positive_int("Np", Np), positive_int("Nc", Nc)
        if self.Nc > self.Np:
            raise ParameterError(f"`Nc` must be <= `Np` = {self.Np}; got {self.Nc}.")
        Q = as_array("Q", Q, (n, n))
        R = as_array("R", R, (m, m))
        if np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) < -1e-12:
            raise ParameterError("`Q` must be positive semidefinite.")
        if np.min(np.linalg.eigvalsh(0.5 * (R + R.T))) <= 0:
            raise ParameterError(f"`R` must be positive definite; got eigenvalues "
                                 f"{np.linalg.eigvalsh(0.5 * (R + R.T)).tolist()}.")
        Pt = np.zeros((n, n)) if P is None else as_array("P", P, (n, n))
        self.u_min, self.u_max = as_array("u_min", u_min, (m,)), as_array("u_max", u_max, (m,))
        self.du_min, self.du_max = (as_array("du_min", du_min, (m,)),
                                    as_array("du_max", du_max, (m,)))
        if np.any(self.u_min > self.u_max):
            raise ParameterError(f"`u_min` must be <= `u_max`; got {self.u_min.tolist()} and "
                                 f"{self.u_max.tolist()}.")
        if np.any(self.du_min > 0) or np.any(self.du_max < 0):
            raise ParameterError(f"`du_min` must be <= 0 <= `du_max` (holding the input must be "
                                 f"allowed); got {self.du_min.tolist()} and "
                                 f"{self.du_max.tolist()}.")
        if solver not in QP_BACKENDS:
            from automaton.exceptions import did_you_mean
            raise ParameterError(f"`solver` must be one of {sorted(QP_BACKENDS)}; got {solver!r}"
                                 f"{did_you_mean(str(solver), QP_BACKENDS)}.")
        self.A, self.B, self.Q, self.R, self.P = A, B, Q, R, Pt
        self.n, self.m = n, m
        self._condense()
        self.backend = QP_BACKENDS[solver](self.H, self._Tc)
        self.stats = SolveStats()
        self.fallbacks = 0
        self._plan = np.zeros(self.Nc * m)

    def _condense(self) -> None:
        n, m, Np, Nc = self.n, self.m, self.Np, self.Nc
        A, B = self.A, self.B
        Phi = np.zeros((Np * n, n))
        Gam = np.zeros((Np * n, Np * m))  # x_{k+1..k+Np} from u_{k..k+Np-1}
        Ai = np.eye(n)
        powers = [np.eye(n)]
        for i in range(Np):
            Ai = A @ Ai
            Phi[i * n:(i + 1) * n] = Ai
            powers.append(Ai)
        for i in range(Np):
            for j in range(i + 1):
                Gam[i * n:(i + 1) * n, j * m:(j + 1) * m] = powers[i - j] @ B
        # u_{k+i} = u_prev + sum_{j <= min(i, Nc-1)} du_j : U = 1 u_prev + T dU
        T = np.zeros((Np * m, Nc * m))
        for i in range(Np):
            for j in range(min(i, Nc - 1) + 1):
                T[i * m:(i + 1) * m, j * m:(j + 1) * m] = np.eye(m)
        ones = np.tile(np.eye(m), (Np, 1))
        Qb = np.kron(np.eye(Np), self.Q)
        Qb[-n:, -n:] += self.P
        M = Gam @ T
        self.H = 2.0 * (M.T @ Qb @ M + np.kron(np.eye(Nc), self.R))
        self.H = 0.5 * (self.H + self.H.T)
        self.Fx = 2.0 * M.T @ Qb @ Phi
        self.Fu = 2.0 * M.T @ Qb @ Gam @ ones
        self._Tc = T[:Nc * m].copy()           # u_{k..k+Nc-1} = 1 u_prev + Tc dU
        Hinv = np.linalg.inv(self.H)
        self.Kx, self.Ku = -Hinv @ self.Fx, -Hinv @ self.Fu
        self._du_lo = np.tile(self.du_min, Nc)
        self._du_hi = np.tile(self.du_max, Nc)
        self._u_lo = np.tile(self.u_min, Nc)
        self._u_hi = np.tile(self.u_max, Nc)
        # Fast-path check: v = W [x; u_prev] = [dU; u_k..u_{k+Nc-1}] of the unconstrained
        # plan must lie within centre +- half-width (one matvec and one comparison).
        ones_c = np.tile(np.eye(m), (Nc, 1))
        self._W = np.vstack([np.hstack([self.Kx, self.Ku]),
                             np.hstack([self._Tc @ self.Kx, self._Tc @ self.Ku + ones_c])])
        lo = np.concatenate([self._du_lo, self._u_lo])
        hi = np.concatenate([self._du_hi, self._u_hi])
        self._centre, self._half = 0.5 * (lo + hi), 0.5 * (hi - lo) + 1e-9
        self._F = np.hstack([self.Fx, self.Fu])  # f = F [x; u_prev]
        self._lo, self._hi = lo.copy(), hi.copy()  # QP bounds, refreshed in place per solve
        self._S = np.vstack([np.eye(Nc * m), self._Tc])
        self._Phi, self._Gam, self._T, self._Qb, self._ones = Phi, Gam, T, Qb, ones

    # -- public -------------------------------------------------------------------------------
    def solve(self, x, u_prev, *, du0_bounds: tuple | None = None) -> np.ndarray:
        """Return u_k (m,) for state ``x`` (n,) and last input ``u_prev`` (m,).

        ``du0_bounds = (lo, hi)`` replaces the bounds on the first increment
        (the tube MPC tightens them step by step).
        """
        x = as_array("x", x, (self.n,))
        u_prev = as_array("u_prev", u_prev, (self.m,))
        return self._solve(x, u_prev, du0_bounds)

    def cost(self, x, u_prev, dU) -> float:
        """The MPC cost J of the plan ``dU`` (Nc*m,) from ``x`` and ``u_prev``."""
        X = self._Phi @ x + self._Gam @ (self._ones @ u_prev + self._T @ dU)
        return float(X @ self._Qb @ X + dU @ np.kron(np.eye(self.Nc), self.R) @ dU)

    def _feasible(self, dU: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float = 1e-7
                  ) -> bool:
        v = self._S @ dU  # [dU; T_c dU], the constrained quantities
        return bool(((v - lo) >= -tol).all() and ((hi - v) >= -tol).all())

    @property
    def plan(self) -> np.ndarray:
        """The last optimal increments dU (Nc*m,)."""
        return self._plan

    # -- the fast path loops call ------------------------------------------------------------
    def _solve(self, x: np.ndarray, u_prev: np.ndarray, du0_bounds=None) -> np.ndarray:
        t0 = time.perf_counter()
        m, Nc = self.m, self.Nc
        stats = self.stats
        z = np.concatenate((x, u_prev))
        v = self._W @ z
        centre, half = self._centre, self._half
        if du0_bounds is not None:
            centre, half = centre.copy(), half.copy()
            centre[:m] = 0.5 * (du0_bounds[0] + du0_bounds[1])
            half[:m] = 0.5 * (du0_bounds[1] - du0_bounds[0]) + 1e-9
        nd = Nc * m
        dU = v[:nd]
        if (np.abs(v - centre) <= half).all():
            stats.status, stats.iterations, stats.active = "unconstrained", 0, 0
        else:
            lo, hi = self._lo, self._hi
            lo[:m] = self.du_min if du0_bounds is None else du0_bounds[0]
            hi[:m] = self.du_max if du0_bounds is None else du0_bounds[1]
            np.subtract(self._u_lo.reshape(Nc, m), u_prev, out=lo[nd:].reshape(Nc, m))
            np.subtract(self._u_hi.reshape(Nc, m), u_prev, out=hi[nd:].reshape(Nc, m))
            f = self._F @ z
            if du0_bounds is not None and (lo[:m] > hi[:m]).any():
                sol, it, lam = None, 0, None  # an empty box is infeasible, whatever a solver says
            else:
                sol, it, lam = self.backend.solve(f, lo, hi)
                if sol is not None and not self._feasible(sol, lo, hi):
                    sol = None  # a solver answer is checked, never trusted blindly
            if sol is None or not np.isfinite(sol).all():
                # Shifted previous plan; its first increment kept inside the hard bounds on u
                # and du (and inside an override of the first increment if that is not empty).
                sol = np.concatenate([self._plan[m:], np.zeros(m)])
                f_lo = np.maximum(self.du_min, self.u_min - u_prev)
                f_hi = np.minimum(self.du_max, self.u_max - u_prev)
                if du0_bounds is not None:
                    o_lo, o_hi = np.maximum(f_lo, du0_bounds[0]), np.minimum(f_hi, du0_bounds[1])
                    if (o_lo <= o_hi).all():
                        f_lo, f_hi = o_lo, o_hi
                sol[:m] = np.minimum(np.maximum(sol[:m], f_lo), f_hi)
                self.fallbacks += 1
                stats.status, stats.iterations, stats.active = "fallback", it, 0
            else:
                active = 0 if lam is None else int(np.count_nonzero(np.abs(lam) > 1e-9))
                stats.status, stats.iterations, stats.active = "optimal", it, active
            dU = sol
        self._plan = dU
        stats.time_us = 1e6 * (time.perf_counter() - t0)
        return u_prev + dU[:m]
