"""Tube MPC (D5; eqs. 43-45): nominal MPC plus ancillary feedback on the deviation.

``x+ = A x + B u + w``, ``w`` in the box ``W = {|w_j| <= wbar_j}``. The nominal
``z+ = A z + B v`` is steered by an MPC with tightened bounds; the applied
input is ``u = v + K (x - z)`` (eq. 44; ``K = -[Kp Kd]`` is eq. 45). The
deviation ``e = x - z`` obeys ``e+ = A_K e + w`` with ``A_K = A + B K`` and
stays in the minimal robust positively invariant set, of which we use the
epsilon-outer approximation of Rakovic, Kerrigan, Kouramas and Mayne (2005,
"Invariant approximations of the minimal robust positively invariant set",
IEEE TAC 50(3)): with ``s`` and ``alpha`` such that ``A_K^s W ⊆ alpha W``,
``Z = (1 - alpha)^-1 (W ⊕ A_K W ⊕ ... ⊕ A_K^{s-1} W)``. Everything is
computed with support functions, so no polytope library is needed.

Offset-free and reference tracking (DESIGN D22): with a disturbance input
``E`` (the estimate ``d`` of a constant disturbance, ``x+ = A x + B u + E d``)
or a state reference ``r``, the tube acts around the steady-state target
``x_s = r``, ``u_s``: the input with ``(A - I) x_s + B u_s + E d = 0`` in the
least-squares sense, ``u_s = -B^+ (E d + (A - I) r)``, projected onto the FULL
input box U (exact for a B whose columns are orthogonal, as the attitude
model's are). The nominal system is the deviation from the target,
``dz+ = A dz + B v``, regulated to 0 with the tightened bounds U - K Z; the
applied input is ``u = u_s + v + K (x - x_s - dz)``. The first move is exact
against the measured state and the last applied input, so the applied u
meets the hard bounds whenever the nominal problem is feasible, also when the
target uses the margin K Z (see docs/decisions.md, "Offset-free tube").
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.validate import as_array, positive_float

from .lti import design_matrices
from .mpc import LinearMPC, output_rows

__all__ = ["MRPISet", "mrpi_outer", "TubeArrays", "TubeMPC", "lqr_gain"]


#: Nominal states and inputs below this magnitude are flushed to 0 (see solve_rows).
TINY = 1e-150


def lqr_gain(A, B, Q, R) -> np.ndarray:
    """K (m, n) for u = K x minimising sum x'Qx + u'Ru (the discrete LQR, K = -K_lqr).

    ``K = -(R + B'PB)^-1 B'PA`` with P the stabilising solution of the discrete
    algebraic Riccati equation, found by the structure-preserving doubling
    algorithm (Chu, Fan, Lin & Wang 2004, "Structure-preserving algorithms for
    periodic discrete-time algebraic Riccati equations", Int. J. Control 77(8)):
    ``A_{k+1} = A_k W A_k``, ``G_{k+1} = G_k + A_k W G_k A_k'``, ``H_{k+1} = H_k +
    A_k' H_k W A_k`` with ``W = (I + G_k H_k)^-1``, from ``A, B R^-1 B', Q``;
    ``H_k`` converges quadratically to P. Pure numpy: the gain python-control's
    ``dlqr`` gives (a test checks 1e-10) without importing scipy.linalg or
    python-control on the run path.
    """
    A, B, Q, R = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (A, B, Q, R))
    n = A.shape[0]
    Ak, G, H = A.copy(), B @ np.linalg.solve(R, B.T), Q.copy()
    eye = np.eye(n)
    for _ in range(100):
        W = np.linalg.inv(eye + G @ H)
        AW = Ak @ W
        H_next = H + Ak.T @ H @ W @ Ak
        G = G + AW @ G @ Ak.T
        Ak = AW @ Ak
        done = np.max(np.abs(H_next - H)) <= 1e-14 * max(1.0, np.max(np.abs(H_next)))
        H = 0.5 * (H_next + H_next.T)
        if done:
            break
    else:
        raise ParameterError("the discrete Riccati equation of the LQR did not converge: "
                             "(A, B) must be stabilisable and (A, Q) detectable.")
    return -np.linalg.solve(R + B.T @ H @ B, B.T @ H @ A)


class MRPISet:
    """The outer approximation Z, known through its support function."""

    def __init__(self, AK: np.ndarray, w_bar: np.ndarray, s: int, alpha: float, eps: float):
        self.AK, self.w_bar, self.s, self.alpha, self.eps = AK, w_bar, s, alpha, eps
        powers = [np.eye(AK.shape[0])]
        for _ in range(s - 1):
            powers.append(AK @ powers[-1])
        self._powers = np.array(powers)  # (s, n, n)

    def support(self, a) -> float | np.ndarray:
        """h_Z(a) = max_{z in Z} a'z, for a (n,) or several directions (k, n)."""
        a = np.atleast_2d(np.asarray(a, dtype=float))
        # h_W(c) = sum_j |c_j| wbar_j for the box; directions mapped by (A_K^i)'.
        c = np.einsum("ink,dn->dik", self._powers, a)  # (d, s, n): (A_K^i)' a
        h = np.abs(c) @ self.w_bar
        out = h.sum(axis=1) / (1.0 - self.alpha)
        return out if out.size > 1 else float(out[0])

    def box(self) -> np.ndarray:
        """Half-widths of the smallest box containing Z (its support on +-e_j)."""
        return np.atleast_1d(self.support(np.eye(self.AK.shape[0])))  # n = 1: one entry

    def contains(self, e, tol: float = 1e-12) -> bool:
        """A necessary test (the bounding box); exact for the axis directions."""
        return bool(np.all(np.abs(np.asarray(e)) <= self.box() + tol))


def mrpi_outer(AK, w_bar, eps: float = 1e-4, s_max: int = 2000) -> MRPISet:
    """Algorithm 1 of Rakovic et al. (2005) for a box W.

    Finds the smallest s with ``alpha(s) <= eps / (eps + M(s))`` where
    ``alpha(s) = max_j h_W((A_K^s)' e_j) / wbar_j`` and ``M(s) = max_j
    sum_{i<s} max(h_W((A_K^i)' e_j), h_W(-(A_K^i)' e_j))``; then Z is within
    ``eps`` (infinity norm) of the true minimal RPI set.
    """
    AK = as_array("A_K", AK)
    w = as_array("w_bar", w_bar, (AK.shape[0],))
    if np.any(w <= 0):
        raise ParameterError(f"`w_bar` must be > 0 on every axis (a full-dimensional box W); "
                             f"got {w.tolist()}.")
    eps = positive_float("eps", eps)
    if np.max(np.abs(np.linalg.eigvals(AK))) >= 1.0:
        raise ParameterError("A + B K must be Schur stable for a robust invariant set; "
                             f"spectral radius {np.max(np.abs(np.linalg.eigvals(AK))):.4g}.")
    n = AK.shape[0]
    P = np.eye(n)
    acc = np.zeros(n)  # sum_{i<s} h_W((A^i)' e_j) (symmetric W: same for -e_j)
    for s in range(1, s_max + 1):
        acc += np.abs(P) @ w
        P = AK @ P
        alpha = float(np.max((np.abs(P) @ w) / w))
        M = float(np.max(acc))
        if alpha <= eps / (eps + M):
            return MRPISet(AK, w, s, alpha, eps)
    raise ParameterError(f"no s <= {s_max} reaches the accuracy eps = {eps}; A + B K converges "
                         f"too slowly.")


class TubeArrays(NamedTuple):
    """The row maps of a :class:`TubeMPC` as the compiled tube kernel reads them
    (:mod:`components.control.compiled`; the nominal MPC's are its
    :attr:`~components.control.mpc.LinearMPC.kernel_arrays`): the design's own arrays,
    not copies (read them, never write them)."""

    KT: np.ndarray  #: (n, m) K', the ancillary feedback
    AT: np.ndarray  #: (n, n) A'
    BT: np.ndarray  #: (m, n) B'


class TubeMPC:
    """Nominal MPC on z with tightened bounds plus ``u = v + K (x - z)``.

    The design (K, the set Z, the tightened nominal MPC) is shared; the
    per-instance state (nominal z, last nominal input v, plan) lives where the
    instances do: :meth:`solve_rows` takes and updates it for k instances at
    once, and :meth:`start` / :meth:`solve` keep one instance's state here for
    a single plant.

    Parameters
    ----------
    A, B, Np, Nc, Q, R, u_min, u_max, du_min, du_max, P :
        As :class:`~components.control.mpc.LinearMPC` (keyword-only from ``Np``
        on; the hard bounds are those of the applied u).
    w_bar : array (n,)
        Half-widths of the disturbance box W.
    K : array (m, n), optional
        Ancillary gain ``u = v + K (x - z)``; default the discrete LQR of (A, B, Qk, Rk).
    Qk, Rk : arrays, optional
        LQR weights (default the MPC's Q and R).
    eps : float
        Accuracy of the mRPI outer approximation.
    E : array (n, nd), optional
        Input of a constant disturbance whose estimate d the block reads
        (offset-free control): it enters through the steady-state target, not the
        nominal model, so W only has to cover the estimation error and the noise,
        not the whole disturbance.
    reference : bool
        Track a state reference ``r`` (n,) (the target's state) instead of
        regulating to 0, as :class:`~components.control.mpc.LinearMPC` does.
    solver, dt :
        As :class:`~components.control.mpc.LinearMPC`: the QP solver and the
        sample time of the design (a controller block refuses another period).
    x_min, x_max, C, D, y_min, y_max :
        Hard bounds on the true state and output ``y = C x + D u``, as
        :class:`~components.control.mpc.LinearMPC`'s: the nominal problem gets them
        tightened by ``(C + D K) Z`` (the state's by Z), so while ``w`` stays in W and
        the nominal problem is feasible the applied input keeps x and y inside them.
        Not with a target (``E`` or ``reference``).
    """

    def __init__(self, A, B=None, *, Np, Nc, Q, R, u_min, u_max, du_min, du_max, P=None,
                 w_bar, K=None, Qk=None, Rk=None, eps: float = 1e-4, E=None,
                 reference: bool = False, solver: str = "daqp", dt: float | None = None,
                 x_min=None, x_max=None, C=None, D=None, y_min=None, y_max=None):
        A, B, dt = design_matrices(A, B, dt)  # a python-control system: its (A, B) at dt
        A, B = as_array("A", A), as_array("B", B)
        n, m = B.shape
        if K is None:
            Qk = np.asarray(Q) if Qk is None else Qk
            Rk = np.asarray(R) if Rk is None else Rk
            K = lqr_gain(A, B, Qk, Rk)
        self.K = as_array("K", K, (m, n))
        #: the sample time (s) of the design, or None (see LinearMPC's ``dt``)
        self.dt = None if dt is None else positive_float("dt", dt)
        self.AK = A + B @ self.K
        self.w_bar = as_array("w_bar", w_bar, (n,))
        self.Z = mrpi_outer(self.AK, self.w_bar, eps)
        u_min, u_max = as_array("u_min", u_min, (m,)), as_array("u_max", u_max, (m,))
        du_min, du_max = as_array("du_min", du_min, (m,)), as_array("du_max", du_max, (m,))
        # U minus K Z: per input j, h_{KZ}(e_j) = h_Z(K' e_j) (Z is symmetric).
        self.kz = np.atleast_1d(self.Z.support(self.K))
        v_min, v_max = u_min + self.kz, u_max - self.kz
        # Later increments: e_{i+1} - e_i in (A_K - I) Z + W.
        d = self.Z.support(self.K @ (self.AK - np.eye(n)))
        d = np.atleast_1d(d) + np.abs(self.K) @ self.w_bar
        self.kdz = d
        dv_min, dv_max = du_min + d, du_max - d
        if np.any(v_min >= v_max) or np.any(dv_min > 0) or np.any(dv_max < 0):
            raise ParameterError(
                f"the tightened constraints are empty: W (w_bar = {self.w_bar.tolist()}) with "
                f"K = {np.round(self.K, 4).tolist()} needs input margin {self.kz.tolist()} of "
                f"u bounds {u_max.tolist()} and rate margin {d.tolist()} of du bounds "
                f"{du_max.tolist()}; shrink W or soften K.")
        self.u_min, self.u_max, self.du_min, self.du_max = u_min, u_max, du_min, du_max
        # State and output bounds, hard: y = C x + D u = (C z + D v) + (C + D K) e with e in
        # Z, so the nominal's bounds are Y minus (C + D K) Z, row by row by the support
        # function: h_Z((C_j + D_j K)') on both sides (Z is symmetric).
        Cy, Dy, y_lo, y_hi = output_rows(n, m, x_min, x_max, C, D, y_min, y_max)
        self.Cy, self.Dy, self.y_lo, self.y_hi = Cy, Dy, y_lo, y_hi
        #: the tightening of each state/output bound (p,)
        self.y_margin = np.atleast_1d(self.Z.support(Cy + Dy @ self.K)) if len(y_lo) else \
            np.zeros(0)
        if len(y_lo) and (E is not None or reference):
            raise ParameterError("state/output bounds need a tube without a target (no `E`, "
                                 "reference=False): the target would shift them per step.")
        ty_lo, ty_hi = y_lo + self.y_margin, y_hi - self.y_margin
        bad = np.flatnonzero(ty_lo >= ty_hi)
        if len(bad):
            j = int(bad[0])
            raise ParameterError(
                f"the tightened state/output constraints are empty: W (w_bar = "
                f"{self.w_bar.tolist()}) with K = {np.round(self.K, 4).tolist()} needs margin "
                f"{self.y_margin[j]:.6g} on both sides of bound row {j} (y = "
                f"{np.round(Cy[j], 6).tolist()} x + {np.round(Dy[j], 6).tolist()} u in "
                f"[{y_lo[j]:.6g}, {y_hi[j]:.6g}]); shrink W, stiffen K or widen the bound.")
        yb = {} if not len(y_lo) else dict(C=Cy, D=Dy, y_min=ty_lo, y_max=ty_hi)
        self.nominal = LinearMPC(A, B, Np=Np, Nc=Nc, Q=Q, R=R, u_min=v_min, u_max=v_max,
                                 du_min=dv_min, du_max=dv_max, P=P, solver=solver, dt=dt, **yb)
        self.A, self.B = A, B
        self.E = None if E is None else as_array("E", E, (n, None))
        self.nd = 0 if self.E is None else self.E.shape[1]
        self.reference = bool(reference)
        # The target's input u_s = -B^+ (E d + (A - I) r), as row maps d -> u_s, r -> u_s.
        Bp = np.linalg.pinv(B)
        self._SdT = None if self.E is None else -(Bp @ self.E).T.copy()
        self._SrT = -(Bp @ (A - np.eye(n))).T.copy() if self.reference else None
        self._AT, self._BT, self._KT = A.T.copy(), B.T.copy(), self.K.T.copy()
        self.n, self.m = n, m
        self.z = np.zeros(n)
        self.v_prev = np.zeros(m)
        self.clipped = 0  #: steps of :meth:`solve` whose u had to be projected onto the bounds
        self._xs, self._us = (n,), (m,)
        # solve's compiled fast path, made on first use (False: none)
        self._one: tuple | Literal[False] | None = None

    def copy(self) -> TubeMPC:
        """This tube with its own solver state (its nominal MPC's :meth:`LinearMPC.copy
        <components.control.mpc.LinearMPC.copy>`, its own single instance); the sets and
        matrices are shared, read only."""
        import copy

        new = copy.copy(self)
        new.nominal = self.nominal.copy()
        new.z, new.v_prev, new.clipped = self.z.copy(), self.v_prev.copy(), 0
        new._one = None
        return new

    @classmethod
    def from_lti(cls, sys, *, dt: float | None = None, **design) -> TubeMPC:
        """The tube-MPC of the python-control system ``sys``, as
        :meth:`LinearMPC.from_lti <components.control.mpc.LinearMPC.from_lti>`; the same
        as ``TubeMPC(sys, dt=dt, **design)``."""
        return cls(sys, dt=dt, **design)

    @property
    def kernel_arrays(self) -> TubeArrays:
        """The row maps as the compiled kernel reads them (:class:`TubeArrays`)."""
        return TubeArrays(self._KT, self._AT, self._BT)

    @property
    def tube_size(self) -> np.ndarray:
        """Half-widths of the bounding box of Z per state."""
        return self.Z.box()

    @property
    def targets(self) -> bool:
        """Whether the tube acts around a steady-state target (an ``E`` or a reference)."""
        return self._SdT is not None or self._SrT is not None

    def target_rows(self, d=None, r=None) -> np.ndarray | None:
        """The target inputs u_s (k, m) for estimates ``d`` (k, nd) and references
        ``r`` (k, n), inside the full input box; None without a target."""
        if not self.targets:
            return None
        us = 0.0
        if self._SdT is not None:
            us = us + d @ self._SdT
        if self._SrT is not None:
            us = us + r @ self._SrT
        return np.minimum(np.maximum(us, self.u_min), self.u_max)

    def start_rows(self, X: np.ndarray, U_prev: np.ndarray, d=None, r=None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Nominal state and input of instances entering the tube: ``z := x - x_s``
        (so the deviation ``x - x_s - z = 0`` is in Z) and ``v := u_prev - u_s``
        clipped to the nominal bounds (``x_s = 0``, ``u_s = 0`` without a target)."""
        us = self.target_rows(d, r)
        z = X - r if r is not None and self._SrT is not None else X.copy()
        v = U_prev if us is None else U_prev - us
        return z, np.clip(v, self.nominal.u_min, self.nominal.u_max)

    def start(self, x, u_prev, *, d=None, r=None) -> None:
        """Reset this object's single instance (see :meth:`start_rows`)."""
        # x and u_prev are required: None reaches start_rows and fails there, as it always has
        z, v = self.start_rows(*(None if a is None else np.atleast_2d(np.asarray(a, dtype=float))  # type: ignore[arg-type]
                                 for a in (x, u_prev, d, r)))
        self.z, self.v_prev = z[0], v[0]

    def solve_rows(self, X, U_prev, z, v_prev, plans, d=None, r=None, *, active=None,
                   qp=None, constrained: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One tube step for k instances (rows); ``z``, ``v_prev`` and ``plans`` are
        updated in place (with a target they are the deviation from it); ``d``
        (k, nd) is the disturbance estimate when the design has an ``E``, ``r``
        (k, n) the reference when it tracks one; ``active``, ``qp`` and ``constrained``
        (every row's nominal move is known to need the QP) as
        :meth:`LinearMPC.solve_rows <components.control.mpc.LinearMPC.solve_rows>`.

        Returns
        -------
        U : array (k, m)
            The applied inputs.
        status : array (k,)
            The nominal MPC's status codes.
        projected : array (k,) of bool
            Rows whose u had to be projected onto the hard bounds (only when
            ``x - z`` has left Z: a disturbance outside W).
        """
        us = self.target_rows(d, r)
        Ke = ((X if self._SrT is None else X - r) - z) @ self._KT
        if us is not None:
            Ke += us  # the feedback acts around the target: u = u_s + v + K e
        # The first step is exact against the measured e and u_{k-1}: u_k = v_k + K e_k must
        # meet u_min <= u_k <= u_max and du_min <= u_k - u_{k-1} <= du_max.
        u_lo = np.maximum(self.u_min, U_prev + self.du_min)
        u_hi = np.minimum(self.u_max, U_prev + self.du_max)
        lo = u_lo - Ke - v_prev
        hi = u_hi - Ke - v_prev
        lo = np.minimum(lo, hi)  # an empty box (e far outside Z) goes to the fallback
        V, status = self.nominal.solve_rows(np.hstack((z, v_prev)), plans, (lo, hi),
                                            active=active, qp=qp, constrained=constrained)
        U = V + Ke
        out = (U < u_lo - 1e-12).any(axis=1) | (U > u_hi + 1e-12).any(axis=1)
        if out.any():
            # Project onto the hard bounds, which always intersect because u_{k-1} is
            # inside them; counted by the caller.
            U[out] = np.minimum(np.maximum(U[out], u_lo[out]), u_hi[out])
        z[:] = z @ self._AT + V @ self._BT
        v_prev[:] = V
        # The nominal system converges geometrically to 0: below TINY, meaningless for any
        # physical state, it is flushed to 0 before it reaches the subnormal numbers,
        # whose arithmetic is about 100 times slower on common CPUs (the kernel does
        # the same).
        z[np.abs(z) < TINY] = 0.0
        v_prev[np.abs(v_prev) < TINY] = 0.0
        return U, status, out

    def solve(self, x: np.ndarray, u_prev: np.ndarray, *, d=None, r=None) -> np.ndarray:
        """The applied input u_k of this object's single instance; advances z (``d`` and
        ``r`` as in :meth:`solve_rows`, for one instance).

        Float arrays of the right shapes for a design without a target whose nominal
        move is unconstrained take a compiled fast path (one kernel call); everything
        else (and every nominal move that needs the QP) takes the checked path.
        """
        if d is None and r is None and type(x) is np.ndarray and type(u_prev) is np.ndarray \
                and x.shape == self._xs and u_prev.shape == self._us \
                and x.dtype == np.float64 and u_prev.dtype == np.float64:
            one = self._one if self._one is not None else self._lone()
            if one:
                b, call = one
                nom = self.nominal
                if self.z is not b.zrow:  # set by start() or the checked path
                    b.Zs[0] = self.z
                if self.v_prev is not b.vrow:
                    b.Vs[0] = self.v_prev
                if nom._plan is not b.prow:
                    b.plans[0] = nom._plan
                b.X[0], b.U_prev[0] = x, u_prev
                if not call():
                    self.z, self.v_prev, nom._plan = b.zrow, b.vrow, b.prow
                    if b.projected[0]:
                        self.clipped += 1
                        b.projected[0] = 0
                    return b.U[0].copy()
        return self._solve_checked(x, u_prev, d, r)

    def _lone(self) -> tuple | Literal[False]:
        """The compiled single-call path (buffers and call), or False without the kernels
        (or with ``HYCOSIM_KERNEL=numpy``, or for a design with a target)."""
        from hycosim.automaton.native import Buffers, library

        from .compiled import fits, tube_select

        nom = self.nominal
        lib = None if self.targets or not fits(nom, self.n, self.m) else \
            library("tube")
        if lib is None:
            self._one = False
            return False
        n, m = self.n, self.m
        b = Buffers(X=(1, n), U_prev=(1, m), Zs=(1, n), Vs=(1, m), plans=(1, nom.Nc * m),
                    U=(1, m), projected=np.zeros(1, np.int64), counts=np.zeros((1, 3), np.int64),
                    rej=np.zeros(1, np.int64))
        b.zrow, b.vrow, b.prow = b.Zs[0], b.Vs[0], b.plans[0]
        self._one = (b, tube_select(lib, self, b, None, 0, b.U))
        return self._one

    def _solve_checked(self, x, u_prev, d, r) -> np.ndarray:
        if (d is None) != (self._SdT is None) or (r is None) != (self._SrT is None):
            raise ParameterError(f"`d` is {'required' if self.E is not None else 'not used'} "
                                 f"and `r` {'required' if self.reference else 'not used'} by "
                                 f"this tube; got d={d!r}, r={r!r}.")
        z, v = self.z[None].copy(), self.v_prev[None].copy()
        plans = self.nominal.plan[None].copy()
        row = [None if a is None else np.asarray(a, dtype=float)[None] for a in (d, r)]
        U, status, out = self.solve_rows(np.asarray(x, dtype=float)[None],
                                         np.asarray(u_prev, dtype=float)[None], z, v, plans,
                                         *row)
        self.z, self.v_prev, self.nominal._plan = z[0], v[0], plans[0]
        self.nominal.fallbacks += int(status[0] == 2)
        self.clipped += int(out[0])
        return U[0]

    def get_state(self):
        """Nominal state, last nominal input and plan of the single instance (for rollback)."""
        return self.z.copy(), self.v_prev.copy(), self.nominal.plan.copy()

    def set_state(self, state) -> None:
        z, v, plan = state
        self.z, self.v_prev, self.nominal._plan = z.copy(), v.copy(), plan.copy()
