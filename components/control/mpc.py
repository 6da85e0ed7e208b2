"""Linear MPC with hard bounds on the input and its rate (D4; eqs. 34-42).

For ``x+ = A x + B u (+ E d)``, Np >= Nc >= 1, the problem is::

    min  sum_{i=1..Np} (x_{k+i} - r)' Q (x_{k+i} - r) (+ (x_{k+Np} - r)' P (x_{k+Np} - r))
         + sum_{i=0..Nc-1} du_{k+i}' R du_{k+i}
    s.t. u_min <= u_{k+i} <= u_max,  du_min <= du_{k+i} <= du_max,  i = 0..Nc-1,

and optional bounds on the predicted states and outputs (``x_min <= x_{k+i} <=
x_max``, i = 1..Np; ``y_min <= C x_{k+i} + D u_{k+i} <= y_max``, i = 0..Np), hard or softened
with an exact l1 penalty (``soft``: ``+ rho sum(s)``, one slack s >= 0 per bound and
step; see :meth:`LinearMPC.default_penalty`), with an optional constant state
reference ``r`` and a known (or estimated)
disturbance ``d`` held over the horizon (an affine term ``c`` is ``E = c``,
``d = 1``),
``du_{k+i} = u_{k+i} - u_{k+i-1}`` and the input held after Nc
(``u_{k+i} = u_{k+Nc-1}`` for i >= Nc; it meets the same bounds because it
is the last free input). It is condensed once into a dense QP in
``dU = [du_k .. du_{k+Nc-1}]``: ``min 1/2 dU' H dU + (F z)' dU`` with the
stacked ``z = [x, u_prev, r, d]`` (r and d only where configured).
For a linear model with quadratic cost Gauss-Newton is exact in one
iteration, so this QP *is* the Gauss-Newton step of the paper. The
unconstrained minimiser ``dU = K z`` is tried first; the QP runs only when it
violates a bound. The rows that need the QP are solved together by a
primal-dual active set on the bounds (:meth:`LinearMPC._active_set`; in C for
all rows in one call when the kernels are built), warm-started from each
instance's last active set; a row it cannot settle goes to the QP solver
(DAQP by default), and a failed solve falls back to the shifted previous plan,
kept inside the hard bounds.

State and output bounds join v as further rows (``v = [dU; u; Y]``, ``Y = Gy dU +
Fy z``), so the box test, the active set and the QP treat them as they treat the input's;
a softened design takes the active set's (hard) answer only when its multipliers are
below the penalty, else solves the softened QP in ``[dU; s]``. The compiled kernels hold
input boxes only: such a design takes the numpy path (:func:`components.native.fits`).

One design serves many instances: :meth:`LinearMPC.solve_rows` solves k
problems at once (one matrix product and one box test for all; a QP only for
the rows that fail it) and keeps no per-instance state, so identical agents
share one design. :meth:`LinearMPC.solve` is the validated single-problem
call, which keeps its own plan and statistics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from hycosim.automaton.exceptions import ParameterError, ShapeError
from hycosim.automaton.native import Buffers, library
from hycosim.automaton.validate import as_array, positive_float, positive_int

from .compiled import fits, mpc_select
from .lti import design_matrices

__all__ = ["FALLBACK", "OPTIMAL", "QP_BACKENDS", "UNCONSTRAINED", "KernelArrays", "LinearMPC",
           "SolveStats"]

#: Status codes of :meth:`LinearMPC.solve_rows`, one per row.
UNCONSTRAINED, OPTIMAL, FALLBACK = 0, 1, 2
_STATUS = ("unconstrained", "optimal", "fallback")

#: Stands for an infinite bound in the QPs (the solvers' own infinity differs).
BIG = 1e20
#: The slacks' quadratic weight (times H's largest diagonal entry): it keeps the softened QP
#: strictly convex without changing where the l1 penalty is exact (its gradient at s = 0 is 0).
SLACK_WEIGHT = 1e-6
#: A slack above this counts as used (the plan leaves an output bound).
SLACK_TOL = 1e-9


def output_rows(n: int, m: int, x_min=None, x_max=None, C=None, D=None, y_min=None,
                y_max=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The constrained outputs of a design as rows ``y = Cy x + Dy u`` with bounds
    ``y_lo <= y <= y_hi`` (inf stands for none): the finite state bounds first (rows
    of the identity), then the rows of ``C``/``D`` with a finite bound; infinite
    bounds become :data:`BIG`. Returns ``(Cy (p, n), Dy (p, m), y_lo (p,), y_hi (p,))``.
    """
    def bounds(lo_name, lo, hi_name, hi, k):
        out = []
        for name, v, sign in ((lo_name, lo, -1.0), (hi_name, hi, 1.0)):
            if v is None:
                out.append(np.full(k, sign * np.inf))
                continue
            a = np.asarray(v, dtype=float)
            a = np.broadcast_to(a, (k,)).copy() if a.ndim == 0 else a
            if a.shape != (k,):
                raise ShapeError(f"`{name}` must have shape ({k},); got shape {a.shape}.")
            if np.isnan(a).any() or (a == -sign * np.inf).any():
                raise ParameterError(f"`{name}` must hold numbers or {'+' if sign > 0 else '-'}"
                                     f"inf (no bound); got {a.tolist()}.")
            out.append(a)
        if (out[0] >= out[1]).any():
            raise ParameterError(f"`{lo_name}` must be < `{hi_name}`; got {out[0].tolist()} and "
                                 f"{out[1].tolist()}.")
        return out

    xlo, xhi = bounds("x_min", x_min, "x_max", x_max, n)
    keep = np.isfinite(xlo) | np.isfinite(xhi)
    Cy, Dy = [np.eye(n)[keep]], [np.zeros((int(keep.sum()), m))]
    lo, hi = [xlo[keep]], [xhi[keep]]
    if C is not None or D is not None or y_min is not None or y_max is not None:
        if C is None and D is None:
            raise ParameterError("`y_min`/`y_max` need an output map `C` and/or `D`; got "
                                 "neither.")
        Ca = None if C is None else as_array("C", C, (None, n))
        Da = None if D is None else as_array("D", D, (None, m))
        first = Ca if Ca is not None else Da  # one of them is given (checked above)
        k = 0 if first is None else first.shape[0]
        if Ca is not None and Da is not None and Da.shape[0] != k:
            raise ShapeError(f"`D` must have shape ({k}, {m}) like `C`; got shape {Da.shape}.")
        Ca = np.zeros((k, n)) if Ca is None else Ca
        Da = np.zeros((k, m)) if Da is None else Da
        ylo, yhi = bounds("y_min", y_min, "y_max", y_max, k)
        keep = np.isfinite(ylo) | np.isfinite(yhi)
        Cy.append(Ca[keep])
        Dy.append(Da[keep])
        lo.append(ylo[keep])
        hi.append(yhi[keep])
    y_lo, y_hi = np.concatenate(lo), np.concatenate(hi)
    return (np.vstack(Cy), np.vstack(Dy), np.clip(y_lo, -BIG, BIG), np.clip(y_hi, -BIG, BIG))


#: The most bounds the batched active set holds at once (``QP_MAXA`` in kernels.c); a
#: row that needs more goes to the QP solver.
QP_MAX_ACTIVE = 64


class KernelArrays(NamedTuple):
    """The condensed problem of a :class:`LinearMPC` as the compiled controller kernels
    read it (:mod:`components.control.compiled`): the design's own arrays, not copies, so
    their addresses hold for the design's life (read them, never write them)."""

    WT: np.ndarray  #: (nz, nv) W', with v = W z the unconstrained plan's du and u
    centre: np.ndarray  #: (nv,) the centres of the bounds on v
    half: np.ndarray  #: (nv,) their half widths (+ 1e-9)
    M: np.ndarray  #: (nv, nv) S H^-1 S', the batched active set's matrix
    lo: np.ndarray  #: (nv,) the lower bounds on v
    hi: np.ndarray  #: (nv,) the upper bounds on v
    nv: int  #: the entries of v: 2 Nc m, plus the state/output bounds over the horizon
    maxit: int  #: the active set's iteration limit
    nd: int  #: Nc m, the plan's entries (the first of v)


@dataclass
class SolveStats:
    """Statistics of the last :meth:`LinearMPC.solve`."""

    status: str = "none"       #: 'unconstrained', 'optimal', 'fallback'
    iterations: int = 0        #: QP active-set iterations (0 on the fast path)
    active: int = 0            #: number of bounds active at the solution


class _DAQP:
    """DAQP's reusable model: set up once, update the linear term and bounds."""

    name = "daqp"

    def __init__(self, H, A_con):
        import daqp

        self.model = daqp.Model()
        self.H, self.A = np.ascontiguousarray(H), np.ascontiguousarray(A_con)
        self.ready = False

    def reset(self) -> None:
        """Forget the warm start (a run starts cold, so equal seeds give equal runs)."""
        self.ready = False

    #: whether the last solve found the problem infeasible (DAQP's exit flag -1), as
    #: against failing on a feasible one
    infeasible = False

    def solve(self, f, lo, hi):
        if not self.ready:
            flag, _ = self.model.setup(self.H, f, self.A, hi, lo)
            self.ready = flag >= 0
        else:
            self.model.update(f=f, bupper=hi, blower=lo)
        x, _, flag, info = self.model.solve()
        self.infeasible = flag == -1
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

    def reset(self) -> None:
        """Nothing to forget: quadprog does not warm-start."""

    #: whether the last solve found the constraints inconsistent (quadprog says so)
    infeasible = False

    def solve(self, f, lo, hi):
        b = np.concatenate([lo, -hi])
        try:
            x, _, _, it, lam, _ = self._qp(self.H, -f, self.C, b, 0)
        except ValueError as exc:
            self.infeasible = "inconsistent" in str(exc)
            return None, 0, None
        self.infeasible = False
        return x, int(it[0]), lam


QP_BACKENDS: dict[str, type[_DAQP] | type[_QuadProg]] = {"daqp": _DAQP,
                                                         "quadprog": _QuadProg}


class LinearMPC:
    """Condensed linear MPC with hard bounds on u and du, and optional state and output
    bounds, hard or soft (see module docstring).

    Parameters
    ----------
    A : array (n, n)
    B : array (n, m)
    Np, Nc : int
        Prediction and control horizons, ``Np >= Nc >= 1``.
    Q : array (n, n), positive semidefinite
        Weight on the state (its deviation from the reference).
    R : array (m, m), positive definite
        Weight on the input increments du.
    u_min, u_max, du_min, du_max : arrays (m,)
        Hard bounds; ``du_min <= 0 <= du_max`` so holding the input is allowed.
    P : array (n, n), optional
        Terminal weight added at x_{k+Np}.
    E : array (n, nd), optional
        Disturbance input: ``x+ = A x + B u + E d`` with d held over the
        horizon (offset-free control passes an estimate; an affine term c is
        ``E = c[:, None]`` with ``d = [1]``).
    reference : bool
        Track a state reference ``r`` (n,) instead of regulating to 0.
    solver : {'daqp', 'quadprog'}
        The QP solver of the constrained steps the batched active set does not
        settle.
    dt : float, optional
        The sample time (s) ``A`` and ``B`` were discretised for; a controller
        block of this design refuses another period (:class:`~automaton.master.Master`
        checks it against the block's period).
    x_min, x_max : arrays (n,), optional
        Bounds on the predicted states ``x_{k+1} .. x_{k+Np}`` (``-inf``/``inf``: none
        on that entry).
    C, D, y_min, y_max : arrays (p, n), (p, m), (p,), (p,), optional
        Bounds on the outputs ``y_{k+i} = C x_{k+i} + D u_{k+i}``, i = 0..Np (the
        input held after Nc; at i = 0 only the rows with a ``D``, which the first move
        reaches).
    soft : bool
        Soften the state and output bounds with one slack per bound and step and the
        exact l1 penalty ``penalty`` (the input bounds stay hard), so the problem is
        always feasible; False: hard (a state the bounds cannot hold goes to the
        fallback).
    penalty : float, optional
        The l1 weight rho of the slacks (default :meth:`default_penalty`); the soft
        problem returns the hard one's solution whenever that is feasible and rho
        exceeds its largest output-bound multiplier.

    Examples
    --------
    >>> mpc = LinearMPC(A, B, Np=20, Nc=10, Q=Q, R=R, u_min=-1, u_max=1,
    ...                 du_min=-0.1, du_max=0.1)                    # doctest: +SKIP
    >>> u = mpc.solve(x, u_prev)                                    # doctest: +SKIP
    """

    #: (iterations, active bounds) of the last QP solved (set by the solve paths)
    _last_qp: tuple[int, ...]

    def __init__(self, A, B=None, *, Np: int, Nc: int, Q, R, u_min, u_max, du_min, du_max,
                 P=None, E=None, reference: bool = False, solver: str = "daqp",
                 dt: float | None = None, x_min=None, x_max=None, C=None, D=None, y_min=None,
                 y_max=None, soft: bool = False, penalty: float | None = None):
        A, B, dt = design_matrices(A, B, dt)  # a python-control system: its (A, B) at dt
        A = as_array("A", A)
        self.dt = None if dt is None else positive_float("dt", dt)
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
        self.E = None if E is None else as_array("E", E, (n, None))
        self.nd = 0 if self.E is None else self.E.shape[1]
        self.reference = bool(reference)

        def bound(name, v):
            return np.broadcast_to(as_array(name, v), (m,)).copy() if np.ndim(v) == 0 else \
                as_array(name, v, (m,))

        self.u_min, self.u_max = bound("u_min", u_min), bound("u_max", u_max)
        self.du_min, self.du_max = bound("du_min", du_min), bound("du_max", du_max)
        if np.any(self.u_min > self.u_max):
            raise ParameterError(f"`u_min` must be <= `u_max`; got {self.u_min.tolist()} and "
                                 f"{self.u_max.tolist()}.")
        if np.any(self.du_min > 0) or np.any(self.du_max < 0):
            raise ParameterError(f"`du_min` must be <= 0 <= `du_max` (holding the input must be "
                                 f"allowed); got {self.du_min.tolist()} and "
                                 f"{self.du_max.tolist()}.")
        if solver not in QP_BACKENDS:
            from hycosim.automaton.exceptions import did_you_mean
            raise ParameterError(f"`solver` must be one of {sorted(QP_BACKENDS)}; got {solver!r}"
                                 f"{did_you_mean(str(solver), QP_BACKENDS)}.")
        self.A, self.B, self.Q, self.R, self.P = A, B, Q, R, Pt
        self.n, self.m = n, m
        #: the constrained outputs y = Cy x + Dy u (rows), their bounds, and the softening
        self.Cy, self.Dy, self.y_lo, self.y_hi = output_rows(n, m, x_min, x_max, C, D, y_min,
                                                             y_max)
        self.p = len(self.y_lo)
        self.soft = bool(soft)
        if self.soft and not self.p:
            raise ParameterError("`soft` needs state or output bounds (x_min, x_max, y_min, "
                                 "y_max); got none.")
        self.penalty = None if penalty is None else positive_float("penalty", penalty)
        #: width of the stacked exogenous vector z = [x, u_prev, r, d]
        self.nz = n + m + (n if self.reference else 0) + self.nd
        self._condense()
        self.backend = QP_BACKENDS[solver](self.H, np.vstack([self._Tc, self._Gy]))
        if self.soft:  # [dU; s]: one slack per output row, l1 weight rho and a tiny quadratic
            ny, nd = len(self._ylo), self.Nc * m
            if self.penalty is None:
                self.penalty = self.default_penalty()
            Hs = np.zeros((nd + ny, nd + ny))
            Hs[:nd, :nd] = self.H
            Hs[nd:, nd:] = SLACK_WEIGHT * np.max(np.abs(np.diag(self.H))) * np.eye(ny)
            As = np.block([[self._Tc, np.zeros((nd, ny))], [self._Gy, -np.eye(ny)],
                           [self._Gy, np.eye(ny)]])
            self._soft_backend = QP_BACKENDS[solver](Hs, As)
            self._soft_backend_A = As
            self._soft_lin = np.full(ny, self.penalty)
        #: rows (of the last :meth:`solve_rows` call's ``Z``) whose plan used a slack: the
        #: hard problem was infeasible there (or its multipliers exceeded the penalty)
        self.softened = np.zeros(0, dtype=np.int64)
        #: rows (of the last :meth:`solve_rows` call's ``Z``) that went to the fallback
        #: because the QP solver found their hard problem infeasible (not a solver failure)
        self.infeasible = np.zeros(0, dtype=np.int64)
        self.stats = SolveStats()
        self.fallbacks = 0
        self._plan = np.zeros(self.Nc * m)
        nv = self._nv_all
        self._act = np.zeros((1, nv), dtype=np.int8)  # solve's warm start
        # solve's fast path: the inputs of one checked shape go straight to W z, and one box
        # test covers the plan and u_prev in [u_min, u_max] (anything else: the checked path)
        sel = np.zeros((m, self.nz))
        sel[:, n:n + m] = np.eye(m)
        self._W1 = np.ascontiguousarray(np.vstack([self._W, sel]))
        self._c1 = np.concatenate([self._centre, 0.5 * (self.u_min + self.u_max)])
        self._h1 = np.concatenate([self._half, 0.5 * (self.u_max - self.u_min) + 1e-9])
        self._nv = nv  # the bounded entries of v: 2 Nc m, plus Np p with output bounds
        # solve's compiled fast path, made on first use (False: none)
        self._one: tuple | Literal[False] | None = None

    def copy(self) -> LinearMPC:
        """This design with its own solver state (the QP backend and its warm start, the
        plan, the statistics of :meth:`solve`); the condensed matrices are shared, read
        only. For a second tuning group of the same settings in one fleet, whose QPs must
        not warm-start from the first group's."""
        import copy

        new = copy.copy(self)
        new.backend = QP_BACKENDS[self.backend.name](self.H, np.vstack([self._Tc, self._Gy]))
        if self.soft:
            new._soft_backend = QP_BACKENDS[self.backend.name](self._soft_backend.H,
                                                               self._soft_backend_A)
        new._plan, new._act = self._plan.copy(), self._act.copy()
        new.stats, new.fallbacks = SolveStats(), 0
        new.softened = np.zeros(0, dtype=np.int64)
        new._one = None
        return new

    @classmethod
    def from_lti(cls, sys, *, dt: float | None = None, **design) -> LinearMPC:
        """The MPC of the python-control system ``sys`` (``StateSpace`` or
        ``TransferFunction``): discrete as it is, continuous discretised by zero-order hold
        with ``dt``; ``design`` are the other parameters (``Np``, ``Q``, bounds, ...).
        The same as ``LinearMPC(sys, dt=dt, **design)``."""
        return cls(sys, dt=dt, **design)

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
        # The linear term f = F z of the stacked z = [x, u_prev, r, d].
        blocks = [2.0 * M.T @ Qb @ Phi, 2.0 * M.T @ Qb @ Gam @ ones]
        if self.reference:
            blocks.append(-2.0 * M.T @ Qb @ np.tile(np.eye(n), (Np, 1)))
        Gd = None
        if self.E is not None:  # x_{k+i} gains sum_{j<i} A^j E d
            Gd = np.zeros((Np * n, self.nd))
            acc = np.zeros((n, self.nd))
            for i in range(Np):
                acc = acc + powers[i] @ self.E
                Gd[i * n:(i + 1) * n] = acc
            blocks.append(2.0 * M.T @ Qb @ Gd)
        self._F = np.hstack(blocks)
        self.Fx, self.Fu = blocks[0], blocks[1]
        # The constrained outputs y_{k+i} = Cy x_{k+i} + Dy u_{k+i}, i = 0..Np (the input
        # held after Nc; at i = 0 only the rows the first move reaches, those with a D),
        # stacked: Y = Gy dU + Fy z. (With D, u_k is bounded with x_k, as the tube needs.)
        p = self.p
        Tb = [T[min(i, Nc - 1) * m:(min(i, Nc - 1) + 1) * m] for i in range(Np + 1)]
        gy, fy, rows = [], [], []
        now = np.flatnonzero(np.abs(self.Dy).sum(axis=1) > 0) if p else np.zeros(0, int)
        for i in range(Np + 1):
            sel = now if i == 0 else np.arange(p)
            if not len(sel):
                continue
            Cs, Ds = self.Cy[sel], self.Dy[sel]
            fx = Cs if i == 0 else Cs @ Phi[(i - 1) * n:i * n]
            g = Ds @ Tb[i] + (0.0 if i == 0 else Cs @ M[(i - 1) * n:i * n])
            fu = Ds + (0.0 if i == 0 else Cs @ (Gam @ ones)[(i - 1) * n:i * n])
            f = [fx, np.broadcast_to(fu, (len(sel), m))]
            if self.reference:
                f.append(np.zeros((len(sel), n)))  # the bounds are on x itself, not x - r
            if Gd is not None:
                f.append(np.zeros((len(sel), self.nd)) if i == 0 else
                         Cs @ Gd[(i - 1) * n:i * n])
            gy.append(g)
            fy.append(np.hstack(f))
            rows.append(sel)
        self._Gy = np.vstack(gy) if gy else np.zeros((0, Nc * m))
        self._Fy = np.vstack(fy) if fy else np.zeros((0, self.nz))
        sel = np.concatenate(rows) if rows else np.zeros(0, int)
        self._ylo, self._yhi = self.y_lo[sel], self.y_hi[sel]
        self._Tc = T[:Nc * m].copy()           # u_{k..k+Nc-1} = 1 u_prev + Tc dU
        Hinv = np.linalg.inv(self.H)
        self.K = -Hinv @ self._F                #: unconstrained plan dU = K z
        self.Kx, self.Ku = self.K[:, :n], self.K[:, n:n + m]
        self._du_lo = np.tile(self.du_min, Nc)
        self._du_hi = np.tile(self.du_max, Nc)
        self._u_lo = np.tile(self.u_min, Nc)
        self._u_hi = np.tile(self.u_max, Nc)
        # Fast-path check: v = W z = [dU; u_k..u_{k+Nc-1}] of the unconstrained plan must
        # lie within centre +- half-width (one product and one comparison for all rows).
        # The outputs' rows follow: v = [dU; u_k..u_{k+Nc-1}; Y], each between fixed bounds.
        ones_c = np.zeros((Nc * m, self.nz))
        ones_c[:, n:n + m] = np.tile(np.eye(m), (Nc, 1))
        self._W = np.vstack([self.K, self._Tc @ self.K + ones_c, self._Gy @ self.K + self._Fy])
        self._WT = np.ascontiguousarray(self._W.T)
        lo = np.concatenate([self._du_lo, self._u_lo, self._ylo])
        hi = np.concatenate([self._du_hi, self._u_hi, self._yhi])
        self._centre, self._half = 0.5 * (lo + hi), 0.5 * (hi - lo) + 1e-9
        self._lo, self._hi = lo.copy(), hi.copy()  # QP bounds, refreshed in place per solve
        self._S = np.vstack([np.eye(Nc * m), self._Tc, self._Gy])
        self._nv_all = len(lo)
        # The batched active set works on v = W z - M_:A lam with M = S H^-1 S' (v[:nd] is
        # dU); the first increment is bounded twice (du_0 and u_0 = u_prev + du_0), which
        # the dual steps handle (a dependent bound only ever replaces its twin).
        M = self._S @ Hinv @ self._S.T
        self._M = np.ascontiguousarray(0.5 * (M + M.T))
        self._vlo, self._vhi = lo.copy(), hi.copy()
        self._maxit = 3 * Nc * m + 10 + 3 * len(self._ylo)
        self._Phi, self._Gam, self._T, self._Qb, self._ones, self._Gd = Phi, Gam, T, Qb, ones, Gd

    # -- public -------------------------------------------------------------------------------
    @property
    def kernel_arrays(self) -> KernelArrays:
        """The condensed problem as the compiled kernels read it (:class:`KernelArrays`);
        with state or output bounds their rows follow the input's in every array (the box
        test and the batched QP treat them alike; the tube's compiled step, which holds
        input boxes only, refuses such a design: :func:`~components.control.compiled.fits`)."""
        return KernelArrays(self._WT, self._centre, self._half, self._M, self._vlo, self._vhi,
                            self._nv, self._maxit, self.Nc * self.m)

    @property
    def n_bounds(self) -> int:
        """The bounded entries of v (the length of a row's active-set warm start):
        ``2 Nc m`` plus the state/output bounds over the horizon."""
        return self._nv

    def stack(self, x, u_prev, r=None, d=None) -> np.ndarray:
        """The exogenous vector(s) ``z = [x, u_prev, r, d]`` of :meth:`solve_rows`,
        for one problem (1-D arguments) or k problems (2-D, one row each)."""
        parts = [x, u_prev]
        if self.reference:
            parts.append(r)
        if self.E is not None:
            parts.append(d)
        return np.concatenate(parts, axis=-1)

    def solve(self, x, u_prev, *, r=None, d=None, du0_bounds: tuple | None = None) -> np.ndarray:
        """Return u_k (m,) for state ``x`` (n,) and last input ``u_prev`` (m,).

        Parameters
        ----------
        x : array (n,)
        u_prev : array (m,)
            Must lie inside ``[u_min, u_max]``: from outside, the bounds on u and on du
            cannot both hold in one step, so this is refused (the controller itself
            never leaves the bounds).
        r : array (n,), required when the MPC tracks a reference
        d : array (nd,), required when the MPC has a disturbance input ``E``
        du0_bounds : (lo, hi), optional
            Replace the bounds on the first increment (the tube MPC tightens them
            step by step); each (m,), with ``lo <= hi``.

        Updates :attr:`stats`, :attr:`plan` and :attr:`fallbacks`. Float arrays of
        the right shapes whose unconstrained plan meets every bound take a fast path
        (a product and one box test: about four 6 x 6 ``np.dot`` calls); everything
        else is checked in full first.
        """
        if du0_bounds is None and type(x) is np.ndarray and type(u_prev) is np.ndarray \
                and x.shape == (self.n,) and u_prev.shape == (self.m,) \
                and x.dtype == np.float64 and u_prev.dtype == np.float64 \
                and (r is None) is not self.reference and (d is None) is (self.E is None) \
                and (r is None or type(r) is np.ndarray and r.shape == (self.n,)
                     and r.dtype == np.float64) \
                and (d is None or type(d) is np.ndarray and d.shape == (self.nd,)
                     and d.dtype == np.float64):
            one = self._one if self._one is not None else self._lone()
            if one:  # the compiled box test of the plan and of u_prev, N = 1
                b, call = one
                b.X[0], b.U_prev[0] = x, u_prev
                if b.extra is not None:
                    b.extra[0] = r if d is None else d if r is None else np.concatenate((r, d))
                if not call():
                    self._plan = b.plans[0].copy()
                    st = self.stats
                    st.status, st.iterations, st.active = "unconstrained", 0, 0
                    return b.U[0].copy()
            else:
                z = np.concatenate((x, u_prev)) if r is None and d is None else \
                    self.stack(x, u_prev, r, d)
                v = self._W1 @ z
                if (np.abs(v - self._c1) <= self._h1).all():  # NaN fails: the checked path
                    self._plan = v[:self.Nc * self.m]
                    st = self.stats
                    st.status, st.iterations, st.active = "unconstrained", 0, 0
                    return u_prev + v[:self.m]
        return self._solve_checked(x, u_prev, r, d, du0_bounds)

    def _lone(self) -> tuple | Literal[False]:
        """The compiled single-call fast path (buffers and call), or False without the
        kernels (or with ``HYCOSIM_KERNEL=numpy``)."""
        lib = library("mpc") if fits(self) and self._nv + self.m <= 512 else None
        if lib is None:
            self._one = False
            return False
        n, m, ne = self.n, self.m, self.nz - self.n - self.m
        b = Buffers(X=(1, n), U_prev=(1, m), extra=(1, ne) if ne else None,
                    plans=(1, self.Nc * m), U=(1, m), Z=(1, self.nz),
                    counts=np.zeros((1, 3), np.int64), rej=np.zeros(1, np.int64),
                    WT1=np.ascontiguousarray(self._W1.T), c1=self._c1, h1=self._h1)
        # the blocks' box test, with the rows that also test u_prev
        call = mpc_select(lib, b, None, 0, b.U, n=n, m=m, WT=b.WT1, centre=b.c1, half=b.h1,
                          nd=self.Nc * m)
        self._one = (b, call)
        return self._one

    def _solve_checked(self, x, u_prev, r, d, du0_bounds) -> np.ndarray:
        x = as_array("x", x, (self.n,))
        u_prev = as_array("u_prev", u_prev, (self.m,))
        if np.any(u_prev < self.u_min - 1e-9) or np.any(u_prev > self.u_max + 1e-9):
            raise ParameterError(f"`u_prev` must lie inside [u_min, u_max] = "
                                 f"[{self.u_min.tolist()}, {self.u_max.tolist()}]; got "
                                 f"{u_prev.tolist()}.")
        if self.reference:
            r = as_array("r", r, (self.n,))
        elif r is not None:
            raise ParameterError("`r` is given but the MPC was built with reference=False.")
        if self.E is not None:
            d = as_array("d", d, (self.nd,))
        elif d is not None:
            raise ParameterError("`d` is given but the MPC has no disturbance input `E`.")
        du0 = None
        if du0_bounds is not None:
            lo0 = np.broadcast_to(as_array("du0_bounds[0]", du0_bounds[0]), (self.m,))
            hi0 = np.broadcast_to(as_array("du0_bounds[1]", du0_bounds[1]), (self.m,))
            if np.any(lo0 > hi0):
                raise ParameterError(f"`du0_bounds` must be a box lo <= hi; got lo = "
                                     f"{lo0.tolist()} and hi = {hi0.tolist()}.")
            du0 = (lo0[None].copy(), hi0[None].copy())
        z = self.stack(x, u_prev, r, d)[None]
        plan = self._plan[None].copy()
        u, status = self.solve_rows(z, plan, du0, active=self._act)
        self._plan = plan[0]
        self.stats.status = _STATUS[status[0]]
        if status[0] == UNCONSTRAINED:
            self.stats.iterations, self.stats.active = 0, 0
        else:
            self.stats.iterations, self.stats.active = self._last_qp
        self.fallbacks += int(status[0] == FALLBACK)
        return u[0]

    def cost(self, x, u_prev, dU, *, r=None, d=None) -> float:
        """The MPC cost J of the plan ``dU`` (Nc*m,) from ``x`` and ``u_prev``."""
        X = self._Phi @ x + self._Gam @ (self._ones @ u_prev + self._T @ dU)
        if self._Gd is not None:
            X = X + self._Gd @ np.asarray(d, dtype=float)
        if self.reference:
            X = X - np.tile(np.asarray(r, dtype=float), self.Np)
        return float(X @ self._Qb @ X + dU @ np.kron(np.eye(self.Nc), self.R) @ dU)

    def has_solution(self, z: np.ndarray, du0=None) -> bool:
        """Whether the hard problem at the stacked ``z`` (:meth:`stack`; ``du0`` = (lo,
        hi) bounds on the first increment, (m,) each) has a feasible plan, its state and
        output bounds included: a linear program on the bounds alone (scipy's HiGHS).
        For telling an infeasible problem from a solver that failed on a feasible one;
        not on the hot path."""
        from scipy.optimize import linprog

        m, n, nd = self.m, self.n, self.Nc * self.m
        z = np.asarray(z, dtype=float)
        u_prev = z[n:n + m]
        lo, hi = self._vlo.copy(), self._vhi.copy()
        if du0 is not None:
            lo[:m], hi[:m] = np.maximum(lo[:m], du0[0]), np.minimum(hi[:m], du0[1])
        if (lo[:m] > hi[:m]).any():
            return False
        lo[nd:2 * nd] = self._u_lo - np.tile(u_prev, self.Nc)
        hi[nd:2 * nd] = self._u_hi - np.tile(u_prev, self.Nc)
        if self.p:
            fy = self._Fy @ z
            lo[2 * nd:], hi[2 * nd:] = self._ylo - fy, self._yhi - fy
        keep_hi, keep_lo = np.isfinite(hi), np.isfinite(lo)
        A = np.vstack([self._S[keep_hi], -self._S[keep_lo]])
        b = np.concatenate([hi[keep_hi], -lo[keep_lo]])
        res = linprog(np.zeros(nd), A_ub=A, b_ub=b, bounds=[(None, None)] * nd,
                      method="highs")
        return res.status == 0

    def _feasible(self, dU: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float = 1e-7
                  ) -> bool:
        v = self._S @ dU  # [dU; T_c dU; Gy dU], the constrained quantities
        return bool(((v - lo) >= -tol).all() and ((hi - v) >= -tol).all())

    def _soft_qp(self, z: np.ndarray, lo: np.ndarray, hi: np.ndarray):
        """The softened QP in ``[dU; s]`` (the output rows of ``lo``/``hi`` already less
        ``Fy z``): ``min 1/2 dU' H dU + (F z)' dU + rho 1's + 1/2 sigma s's`` with
        ``Gy dU - s <= y_hi``, ``Gy dU + s >= y_lo``, ``s >= 0`` and the input bounds hard.
        Returns (dU, iterations, multipliers) or (None, ...) when the solver fails."""
        nd, ny = self.Nc * self.m, len(self._ylo)
        big = np.full(ny, BIG)
        slo = np.concatenate([lo[:nd], np.zeros(ny), lo[nd:2 * nd], -big, lo[2 * nd:]])
        shi = np.concatenate([hi[:nd], big, hi[nd:2 * nd], hi[2 * nd:], big])
        f = np.concatenate([self._F @ z, self._soft_lin])
        x, it, lam = self._soft_backend.solve(f, slo, shi)
        if x is None or not np.isfinite(x).all():
            return None, it, None
        dU, sl = x[:nd], x[nd:]
        v = self._S @ dU
        tol = 1e-7
        y = v[2 * nd:]
        if (v[:2 * nd] - lo[:2 * nd] < -tol).any() or (hi[:2 * nd] - v[:2 * nd] < -tol).any() \
                or (sl < -tol).any() or (y - sl - hi[2 * nd:] > tol).any() \
                or (lo[2 * nd:] - y - sl > tol).any():
            return None, it, None  # checked, never trusted blindly
        self._soft_used = bool((sl > SLACK_TOL).any())
        return dU, it, lam

    def default_penalty(self) -> float:
        """The default l1 weight rho of the softened output bounds (``soft=True``).

        The soft problem returns the hard one's solution whenever the hard one is
        feasible and ``rho > ||lambda*||_inf``, its output bounds' largest Lagrange
        multiplier (the exact penalty theorem; Kerrigan & Maciejowski 2000, "Soft
        constraints and exact penalty functions in model predictive control"). With
        one output bound active, ``lambda = delta / (g' H^-1 g)`` for its violation
        ``delta`` by the unconstrained plan and its row ``g`` of Gy; the default
        takes ``delta`` up to 100 widths of that bound's box (one side's magnitude for
        a one-sided bound), over every row: ``rho = max_j 100 w_j / (g_j' H^-1 g_j)``.
        Pass ``penalty`` for a larger region; :meth:`solve_rows` takes the hard
        solution (the batched active set's) whenever its multipliers are below rho.
        """
        Hinv = np.linalg.inv(self.H)
        g = np.einsum("ij,jk,ik->i", self._Gy, Hinv, self._Gy)
        lo, hi = self._ylo, self._yhi
        w = np.where((np.abs(lo) < BIG) & (np.abs(hi) < BIG), hi - lo,
                     np.minimum(np.abs(lo), np.abs(hi)))
        w = np.where(w > 0, w, 1.0)
        keep = g > 1e-14 * max(1.0, float(np.max(g)))  # rows the plan can move at all
        return float(np.max(100.0 * w[keep] / g[keep])) if keep.any() else 1.0

    @property
    def plan(self) -> np.ndarray:
        """The last optimal increments dU (Nc*m,) of :meth:`solve`."""
        return self._plan

    def reset(self) -> None:
        """Start cold: no plan, no statistics, no solver warm start."""
        self._plan = np.zeros(self.Nc * self.m)
        self._act[:] = 0
        self.stats, self.fallbacks = SolveStats(), 0
        self.backend.reset()

    # -- the fast path loops call ------------------------------------------------------------
    def solve_rows(self, Z: np.ndarray, plans: np.ndarray, du0=None, *,
                   active: np.ndarray | None = None, qp=None, constrained: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Solve k problems at once: no validation (the blocks' hot path).

        Parameters
        ----------
        Z : array (k, nz)
            One stacked ``z = [x, u_prev, r, d]`` per row (see :meth:`stack`).
        plans : array (k, Nc*m)
            The rows' previous plans (for the fallback); overwritten with the new ones.
        du0 : (lo, hi) of arrays (k, m), optional
            Per-row bounds on the first increment.
        active : array (k, 2 Nc m) of int8, optional
            Per-row warm starts of the active set (+1 upper, -1 lower bound active),
            updated in place; without it every QP starts cold.
        qp : the batched QP kernel object, optional
            Solves the QP rows in one compiled call
            (:class:`components.control.compiled.QPTwin`); ``None``: :meth:`_active_set`
            row by row (the reference).
        constrained : bool
            Every row is known to fail the unconstrained move's box test (a kernel's
            test refused it): their QPs are solved straight away, without the test.

        Returns
        -------
        U : array (k, m)
            The inputs u_k.
        status : array (k,) of int
            :data:`UNCONSTRAINED`, :data:`OPTIMAL` or :data:`FALLBACK` per row.
        """
        m, n, nd = self.m, self.n, self.Nc * self.m
        if constrained:  # straight to the batched QP (as the MPC's refused rows go)
            sol = np.ascontiguousarray(plans)
            act = None if active is None else np.ascontiguousarray(active)
            b0 = None if du0 is None else (np.ascontiguousarray(du0[0]),
                                           np.ascontiguousarray(du0[1]))
            status = self._qp_rows(np.ascontiguousarray(Z), sol, b0, np.arange(len(Z)), act, qp)
            self.softened = np.array(self._soft_rows, dtype=np.int64)
            self.infeasible = np.array(self._infeasible_rows, dtype=np.int64)
            plans[:] = sol
            if active is not None:
                active[:] = act
            return Z[:, n:n + m] + sol[:, :m], status
        V = Z @ self._WT
        dev = np.abs(V - self._centre)
        if du0 is None:
            ok = (dev <= self._half).all(axis=1)
        else:
            lo0, hi0 = du0
            ok = (dev[:, m:] <= self._half[m:]).all(axis=1) & \
                (np.abs(V[:, :m] - 0.5 * (lo0 + hi0)) <= 0.5 * (hi0 - lo0) + 1e-9).all(axis=1)
        status = np.zeros(len(Z), dtype=np.int8)
        dU = V[:, :nd]
        if self.soft:
            self.softened = np.zeros(0, dtype=np.int64)
        self.infeasible = np.zeros(0, dtype=np.int64)
        if not ok.all():
            bad = np.flatnonzero(~ok)
            sub = np.ascontiguousarray(Z[bad])
            sol = plans[bad]  # the previous plans: the fallback's start
            act = None if active is None else np.ascontiguousarray(active[bad])
            b0 = None if du0 is None else (np.ascontiguousarray(du0[0][bad]),
                                           np.ascontiguousarray(du0[1][bad]))
            status[bad] = self._qp_rows(sub, sol, b0, np.arange(len(bad)), act, qp)
            if self.soft:
                self.softened = bad[np.array(self._soft_rows, dtype=np.int64)]
            self.infeasible = bad[np.array(self._infeasible_rows, dtype=np.int64)]
            dU[bad] = sol
            if active is not None:
                active[bad] = act
        plans[:] = dU
        return Z[:, n:n + m] + dU[:, :m], status

    def _qp_rows(self, Z: np.ndarray, plans: np.ndarray, du0, rows: np.ndarray,
                 active: np.ndarray | None, qp) -> np.ndarray:
        """The QPs of rows ``rows`` of ``Z``: their plans written to ``plans``, ``active``
        (the warm starts, or None) updated; returns their status codes. The batched
        active set first (the compiled kernel object ``qp`` when given, else
        :meth:`_active_set` row by row, its reference); a row it does not settle goes
        to :meth:`_qp` (the QP solver, then the fallback)."""
        k = len(rows)
        rows = np.ascontiguousarray(rows, dtype=np.int64)
        self._lam_y_of: dict = {}
        self._soft_rows: list = []
        self._infeasible_rows: list = []
        st = np.full(len(Z), FALLBACK, dtype=np.int8)
        info = np.zeros((len(Z), 2), dtype=np.int64)
        if qp is not None:
            lamy = np.zeros(len(Z)) if self.p else None
            qp.solve(self, Z, rows, du0, active, plans, st, info, lamy)
            if lamy is not None:  # what the exact penalty's test below reads (as set by
                for i in rows[st[rows] == OPTIMAL].tolist():  # the reference)
                    self._lam_y_of[i] = float(lamy[i])
        else:
            for i in rows.tolist():
                b0 = None if du0 is None else (du0[0][i], du0[1][i])
                res = self._active_set(Z[i], b0, None if active is None else active[i])
                if res is not None:
                    plans[i], info[i] = res
                    st[i] = OPTIMAL
                    if self.p:
                        self._lam_y_of[i] = self._lam_y
        if self.soft:  # the hard plan is the soft one's only if no multiplier exceeds rho
            for i in rows[st[rows] == OPTIMAL].tolist():
                if self._lam_y_of.get(i, 0.0) > self.penalty:
                    st[i] = FALLBACK
        for i in rows[st[rows] != OPTIMAL].tolist():
            b0 = None if du0 is None else (du0[0][i], du0[1][i])
            plans[i], st[i] = self._qp(Z[i], plans[i], b0)
            info[i] = self._last_qp
            if self.soft and self._soft_used:
                self._soft_rows.append(i)
            if st[i] == FALLBACK and self._qp_infeasible:
                self._infeasible_rows.append(i)
        if k:
            self._last_qp = tuple(int(v) for v in info[rows[-1]])
        return st[rows]

    def _active_set(self, z: np.ndarray, du0, act: np.ndarray | None):
        """One QP by Goldfarb and Idnani's dual active set on the bounds of v
        (``mpc_qp`` in kernels.c is its compiled twin, operation for operation).

        With the active bounds A at their values, ``v = v0 - M_:A lam`` (``v0 = W z``,
        ``M = S H^-1 S'``, ``v[:nd] = dU``). From a dual feasible start (the warm set
        ``act`` when its multipliers have the right signs, else none) the most
        violated bound (beyond 1e-9) is added: its multiplier rises until the bound
        holds, and an active bound whose multiplier reaches 0 on the way is dropped.
        Returns ``(dU, (iterations, active))`` with ``act`` (+1 / -1 / 0 per bound)
        updated, or None when it does not settle (an empty box, NaN, infeasible, more
        than :data:`QP_MAX_ACTIVE` active bounds or ``3 Nc m + 10`` steps).
        """
        M, nv = self._M, self._nv
        # Every sum in the order of the C loops (so both paths agree to rounding): v0 = W z
        # term by term, the small solves on Python floats, the nv-vectors term by term.
        v0 = np.zeros(nv)
        for q in range(self.nz):
            v0 += z[q] * self._WT[q]
        lo, hi = self._vlo.copy(), self._vhi.copy()
        if du0 is not None:
            lo[:self.m], hi[:self.m] = du0
        if not (lo[:self.m] <= hi[:self.m]).all() or np.isnan(v0).any():
            return None

        def bound(j: int, g: int) -> float:
            return float(hi[j] if g > 0 else lo[j])

        def multipliers(W: list, sg: list, L: list) -> list:
            return _chol_bwd(L, _chol_fwd(L, [float(v0[j]) - bound(j, g)
                                              for j, g in zip(W, sg, strict=True)]))

        W = [] if act is None else np.flatnonzero(act).tolist()[:QP_MAX_ACTIVE]
        sg = [] if act is None else [int(act[j]) for j in W]
        lam: list = []
        L: list = []
        if W:  # the warm start, if dual feasible
            Lw = _chol_factor(M, W)
            got = None if Lw is None else multipliers(W, sg, Lw)
            if Lw is None or got is None or any(g * x < 0.0
                                                for g, x in zip(sg, got, strict=True)):
                W, sg, L = [], [], []
            else:
                L, lam = Lw, got
        v = v0.copy()
        for j, x in zip(W, lam, strict=True):
            v -= M[:, j] * x
        it = 0
        while it < self._maxit:
            over, under = v - hi, lo - v
            over[W] = under[W] = -np.inf
            j_hi, j_lo = int(np.argmax(over)), int(np.argmax(under))
            # the first most violated bound, the upper one first (as the C loop scans)
            if over[j_hi] >= under[j_lo] and (over[j_hi] > under[j_lo] or j_hi <= j_lo):
                add, asg, worst = j_hi, 1, over[j_hi]
            else:
                add, asg, worst = j_lo, -1, under[j_lo]
            if not worst > 1e-9:
                break
            mu = 0.0
            while True:  # raise the new multiplier, dropping bounds whose multiplier hits 0
                it += 1
                # l = L^-1 M[W, add], r = -asg M[W, W]^-1 M[W, add], schur the pivot
                r: list = []
                lw: list = []
                schur = float(M[add, add])
                if W:
                    lw = _chol_fwd(L, [float(M[j, add]) for j in W])
                    r = [-asg * x for x in _chol_bwd(L, lw)]
                    for x in lw:
                        schur -= x * x
                viol = asg * (float(v[add]) - bound(add, asg))
                full = schur > 1e-12 * float(M[add, add])
                t_full = viol / schur if full else 0.0
                drop, t_part = -1, 0.0
                for p, (g, x) in enumerate(zip(sg, r, strict=True)):
                    dmu = g * x
                    if dmu < 0.0:
                        tp = (g * lam[p]) / -dmu
                        if drop < 0 or tp < t_part:
                            drop, t_part = p, tp
                if not full and drop < 0:
                    return None  # infeasible
                partial = drop >= 0 and (not full or t_part < t_full)
                t = t_part if partial else t_full
                dv = M[:, add] * asg
                for j, x in zip(W, r, strict=True):
                    dv += M[:, j] * x
                v -= dv * t
                lam = [x + y * t for x, y in zip(lam, r, strict=True)]
                mu += t
                if not partial:  # the bound joins: one more row of L
                    if len(W) == QP_MAX_ACTIVE:
                        return None
                    L.append(lw + [math.sqrt(schur)])
                    W.append(add)
                    sg.append(asg)
                    lam.append(asg * mu)
                    break
                del W[drop], sg[drop], lam[drop]
                Lw = _chol_factor(M, W) if W else []
                if Lw is None:
                    return None
                L = Lw
                if it >= self._maxit:
                    return None
        else:
            return None
        # the multipliers and v afresh from the final active set
        if W:
            Lw = _chol_factor(M, W)
            if Lw is None:
                return None
            lam = multipliers(W, sg, Lw)
        v = v0.copy()
        for j, x in zip(W, lam, strict=True):
            v -= M[:, j] * x
        if (v - hi > 1e-7).any() or (lo - v > 1e-7).any():
            return None
        if act is not None:
            act[:] = 0
            act[W] = sg
        if self.p:  # the largest multiplier of an output bound (the exact penalty's test)
            self._lam_y = max((abs(x) for j, x in zip(W, lam, strict=True)
                               if j >= 2 * self.Nc * self.m), default=0.0)
        return v[:self.Nc * self.m], (it, len(W))

    def _qp(self, z: np.ndarray, plan: np.ndarray, du0) -> tuple[np.ndarray, int]:
        """One constrained solve; the shifted previous plan when it fails."""
        m, n, Nc = self.m, self.n, self.Nc
        nd = Nc * m
        u_prev = z[n:n + m]
        lo, hi = self._lo, self._hi
        lo[:m] = self.du_min if du0 is None else du0[0]
        hi[:m] = self.du_max if du0 is None else du0[1]
        np.subtract(self._u_lo.reshape(Nc, m), u_prev, out=lo[nd:2 * nd].reshape(Nc, m))
        np.subtract(self._u_hi.reshape(Nc, m), u_prev, out=hi[nd:2 * nd].reshape(Nc, m))
        if self.p:  # the outputs' bounds less their part fixed by z
            fy = self._Fy @ z
            np.subtract(self._ylo, fy, out=lo[2 * nd:])
            np.subtract(self._yhi, fy, out=hi[2 * nd:])
        self._soft_used = False
        self._qp_infeasible = False
        if du0 is not None and (lo[:m] > hi[:m]).any():
            sol, it, lam = None, 0, None  # an empty box is infeasible, whatever a solver says
            self._qp_infeasible = True
        elif self.soft:
            sol, it, lam = self._soft_qp(z, lo, hi)
        else:
            sol, it, lam = self.backend.solve(self._F @ z, lo, hi)
            self._qp_infeasible = sol is None and self.backend.infeasible
            if sol is not None and not self._feasible(sol, lo, hi):
                sol = None  # a solver answer is checked, never trusted blindly
        if sol is not None and np.isfinite(sol).all():
            active = 0 if lam is None else int(np.count_nonzero(np.abs(lam) > 1e-9))
            self._last_qp = (it, active)
            return sol, OPTIMAL
        # Shifted previous plan; its first increment kept inside the hard bounds on u and du
        # (and inside an override of the first increment if that is not empty).
        sol = np.concatenate([plan[m:], np.zeros(m)])
        f_lo = np.maximum(self.du_min, self.u_min - u_prev)
        f_hi = np.minimum(self.du_max, self.u_max - u_prev)
        if du0 is not None:
            o_lo, o_hi = np.maximum(f_lo, du0[0]), np.minimum(f_hi, du0[1])
            if (o_lo <= o_hi).all():
                f_lo, f_hi = o_lo, o_hi
        sol[:m] = np.minimum(np.maximum(sol[:m], f_lo), f_hi)
        self._last_qp = (it, 0)
        return sol, FALLBACK


def _chol_factor(M: np.ndarray, W: list) -> list | None:
    """The Cholesky factor (rows of Python floats) of ``M[W, W]``, operation for operation
    as ``chol_factor`` in kernels.c; None when a pivot falls below 1e-13 of the largest
    diagonal entry."""
    G = M[np.ix_(W, W)].tolist()
    a = len(W)
    dmax = 0.0
    for p in range(a):
        dmax = max(dmax, G[p][p])
    L = [[0.0] * (p + 1) for p in range(a)]
    for p in range(a):
        for q in range(p + 1):
            s = G[p][q]
            for r in range(q):
                s -= L[p][r] * L[q][r]
            if p == q:
                if not s > 1e-13 * dmax:
                    return None
                L[p][p] = math.sqrt(s)
            else:
                L[p][q] = s / L[q][q]
    return L


def _chol_fwd(L: list, b: list) -> list:
    """``L^-1 b`` (as ``chol_fwd``)."""
    y = list(b)
    for p in range(len(y)):
        s = y[p]
        for r in range(p):
            s -= L[p][r] * y[r]
        y[p] = s / L[p][p]
    return y


def _chol_bwd(L: list, y: list) -> list:
    """``L^-T y`` (as ``chol_bwd``)."""
    x = list(y)
    for p in range(len(x) - 1, -1, -1):
        s = y[p]
        for r in range(p + 1, len(x)):
            s -= L[r][p] * x[r]
        x[p] = s / L[p][p]
    return x
