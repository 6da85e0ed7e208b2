"""Stability of a loop that switches between two linear controllers (any plant).

The switching controller of :mod:`components.quadrotor.attitude` (D6, D14)
alternates between a primary MPC and a tube MPC on the same plant
``x+ = A x + B u``. Wherever no bound is active, each mode is a linear
feedback (the condensed QP's unconstrained minimiser, ``dU = Kx x + Ku u_prev``,
of which the first m rows are applied), so the loop is a discrete-time switched
linear system ``s+ = M_q s``, q in {primary, tube}. This module builds the two
``M_q`` and decides:

1. **Arbitrary switching**: a common quadratic Lyapunov function, ``P > 0``
   with ``M_q' P M_q - P < 0`` for both q (an LMI; needs cvxpy, the ``lmi``
   extra). The certificate is re-checked by numpy eigenvalues, independently of
   the solver.
2. **Minimum dwell time** where none exists, two bounds:

   - Geromel & Colaneri (2006), "Stability and stabilization of discrete time
     switched systems", Int. J. Control 79(7):719-728, Theorem 1: if there are
     ``P_q > 0`` with ``M_q' P_q M_q - P_q < 0`` and
     ``(M_q^D)' P_r M_q^D - P_q < 0`` for q != r, every switching signal that
     stays at least D steps in each mode is stable. Feasibility is monotone in
     D, so the least D is found by bisection (one LMI per D).
   - The mode-Lyapunov argument (Liberzon, "Switching in Systems and Control",
     2003, Sec. 3.2; discrete form): with ``M_q' P_q M_q - P_q = -I``, each mode
     contracts ``V_q`` by ``lambda_q = max eig(P_q^-1 M_q' P_q M_q) < 1`` per step,
     a switch q -> r multiplies V by at most ``mu = max eig(P_q^-1 P_r)``, so dwell
     ``D > ln(mu) / ln(1 / lambda)`` (``lambda = max lambda_q``) gives
     ``mu lambda^D < 1``: stability. Closed form, no solver; more conservative.

The common augmented state
--------------------------
``s = [x; u_prev; z; v_prev]`` (n + m + n + m): the plant state, the last
applied input (the primary MPC's memory and the input-rate reference of both
modes: switching is bumpless, D14), and the tube's nominal state and last
nominal input. The tube's reset on entry, ``z := x, v_prev := u_prev``, is
built into the primary mode: its rows for ``z`` and ``v_prev`` copy the rows of
``x`` and ``u_prev``, so after any primary step ``z = x`` and ``v_prev =
u_prev`` hold and entering the tube needs no jump map; the tube -> primary reset
("drop z") needs none either, since the primary mode never reads ``z``. The
switched system is therefore exactly ``s+ = M_q s`` for every switching
sequence, without reset matrices (which would otherwise enter every Lyapunov
inequality). Why not the tube's deviation ``e = x - z``: it is the same
state up to an invertible linear map, so nothing changes for stability; the
plant coordinates keep the primary mode's matrix readable.

What it does not cover: steps on which a bound is active (the QP's solution is
then a piecewise-affine law), and the additive disturbance, which the tube's
invariant set handles. Both modes see the same disturbance-free model.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from hycosim.automaton.exceptions import ParameterError

__all__ = [
    "SwitchedModes",
    "analyze_switching",
    "certificate_check",
    "common_quadratic_lyapunov",
    "dwell_time_lmi",
    "dwell_time_lyapunov",
    "primary_feedback",
    "switched_mpc_tube",
]


def primary_feedback(mpc) -> tuple[np.ndarray, np.ndarray]:
    """The applied rows of the unconstrained MPC law: ``du = Kx1 x + Ku1 u_prev``."""
    m = mpc.m
    return np.asarray(mpc.Kx)[:m], np.asarray(mpc.Ku)[:m]


@dataclass
class SwitchedModes:
    """The closed-loop matrices of the two modes on the common augmented state."""

    M: dict[str, np.ndarray]
    blocks: dict[str, slice]   #: where x, u_prev, z, v_prev sit in the augmented state
    description: str

    @property
    def names(self) -> list[str]:
        return list(self.M)


def switched_mpc_tube(mpc, tube, names: tuple[str, str] = ("MPC", "TUBE")) -> SwitchedModes:
    """The primary MPC and the tube MPC as ``s+ = M_q s`` on ``s = [x; u_prev; z; v_prev]``.

    Parameters
    ----------
    mpc : LinearMPC
        Uses ``A, B, n, m, Kx, Ku``.
    tube : TubeMPC
        Uses ``A, B, K`` and ``nominal`` (a LinearMPC on z): ``v = v_prev + Kx1 z +
        Ku1 v_prev``, ``u = v + K (x - z)``.
    """
    A, B, n, m = np.asarray(mpc.A), np.asarray(mpc.B), mpc.n, mpc.m
    if not (np.allclose(tube.A, A) and np.allclose(tube.B, B)):
        raise ParameterError("`tube` must control the same plant (A, B) as `mpc`.")
    K = np.asarray(tube.K)
    if K.shape != (m, n):
        raise ParameterError(f"`tube.K` must have shape ({m}, {n}); got {K.shape}.")
    N = 2 * (n + m)
    sx, su = slice(0, n), slice(n, n + m)
    sz, sv = slice(n + m, 2 * n + m), slice(2 * n + m, N)

    def rows(first: np.ndarray, state: slice, inp: slice) -> np.ndarray:
        """[state+; input+] rows for input+ = ``first`` (m, N) applied to A state + B input."""
        out = np.zeros((n, N))
        out[:, state] = A
        return out + B @ first

    # Primary: u = u_prev + Kx1 x + Ku1 u_prev; z and v_prev copy x+ and u (the tube's reset).
    Kx1, Ku1 = primary_feedback(mpc)
    u1 = np.zeros((m, N))
    u1[:, sx], u1[:, su] = Kx1, np.eye(m) + Ku1
    x1 = rows(u1, sx, su)
    M1 = np.zeros((N, N))
    M1[sx], M1[su], M1[sz], M1[sv] = x1, u1, x1, u1
    # Tube: v = v_prev + Kxn z + Kun v_prev; u = v + K (x - z); u_prev := u.
    Kxn, Kun = primary_feedback(tube.nominal)
    v2 = np.zeros((m, N))
    v2[:, sz], v2[:, sv] = Kxn, np.eye(m) + Kun
    u2 = v2.copy()
    u2[:, sx] += K
    u2[:, sz] -= K
    M2 = np.zeros((N, N))
    M2[sx], M2[su], M2[sz], M2[sv] = rows(u2, sx, su), u2, rows(v2, sz, sv), v2
    desc = (f"s = [x ({n}); u_prev ({m}); z ({n}); v_prev ({m})], {N} states; {names[0]}: "
            f"u = u_prev + Kx1 x + Ku1 u_prev, z+ = x+, v_prev+ = u (the tube's entry reset); "
            f"{names[1]}: v = v_prev + Kx1' z + Ku1' v_prev, u = v + K (x - z).")
    return SwitchedModes({names[0]: M1, names[1]: M2},
                         {"x": sx, "u_prev": su, "z": sz, "v_prev": sv}, desc)


def _cvxpy():
    try:
        import cvxpy as cp
    except ImportError:  # pragma: no cover - depends on the environment
        raise ParameterError("the switched-loop LMI needs cvxpy: pip install 'hycosim[lmi]'"
                             ) from None
    return cp


def _solve(prob, cp) -> None:
    with warnings.catch_warnings():
        # An "inaccurate" solution is judged by the eigenvalue check, not by the solver.
        warnings.simplefilter("ignore", UserWarning)
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:  # pragma: no cover - solver availability
            prob.solve(solver=cp.SCS)


def certificate_check(Ms: Sequence[np.ndarray], P: np.ndarray) -> dict:
    """Independent check of ``P``: ``min eig P`` and, per mode, the largest eigenvalue of
    ``M' P M - P`` relative to ``max eig P`` (negative: V decreases), and the
    contraction ``rho^2 = max eig(P^-1 M' P M)`` of V per step."""
    P = 0.5 * (P + P.T)
    ev = np.linalg.eigvalsh(P)
    if ev[0] <= 0:
        return {"P_min_eig": float(ev[0]), "P_max_eig": float(ev[-1]),
                "max_eig_difference_rel": None, "contraction_per_step": None, "valid": False}
    L = np.linalg.cholesky(P)
    Li = np.linalg.inv(L)
    diff, rho2 = [], []
    for M in Ms:
        D = M.T @ P @ M - P
        diff.append(float(np.linalg.eigvalsh(0.5 * (D + D.T))[-1] / ev[-1]))
        S = Li @ (M.T @ P @ M) @ Li.T
        rho2.append(float(np.linalg.eigvalsh(0.5 * (S + S.T))[-1]))
    return {"P_min_eig": float(ev[0]), "P_max_eig": float(ev[-1]),
            "max_eig_difference_rel": diff, "contraction_per_step": rho2,
            "valid": bool(ev[0] > 0 and max(diff) < 0)}


def common_quadratic_lyapunov(Ms: Sequence[np.ndarray], *, kappa: float = 1e6,
                              sharpen: int = 10) -> dict:
    """Search ``P`` with ``I <= P <= kappa I`` minimising t subject to ``M_q' P M_q - P <= t I``
    for every q; a common quadratic Lyapunov function exists (within the condition
    number ``kappa``) when the eigenvalue check of :func:`certificate_check` passes.
    Then ``sharpen`` bisection steps on c in ``M_q' P M_q <= c P`` (quasi-convex) find a
    P with a near-best guaranteed decrease of V per step.

    Returns ``found``, ``P``, ``check`` (the independent check) and ``status``.
    """
    cp = _cvxpy()
    N = Ms[0].shape[0]
    P = cp.Variable((N, N), symmetric=True)
    t = cp.Variable()
    box = [P >> np.eye(N), P << kappa * np.eye(N)]
    cons = list(box)
    for M in Ms:
        D = M.T @ P @ M - P
        cons.append(0.5 * (D + D.T) << t * np.eye(N))
    prob = cp.Problem(cp.Minimize(t), cons)
    _solve(prob, cp)
    if P.value is None:
        return {"found": False, "P": None, "check": None, "status": prob.status}
    best = 0.5 * (P.value + P.value.T)
    chk = certificate_check(Ms, best)
    if chk["valid"] and sharpen:
        lo, hi = max(_schur(Ms)) ** 2, max(chk["contraction_per_step"])
        c = cp.Parameter(nonneg=True)
        cons = list(box)
        for M in Ms:
            D = M.T @ P @ M - c * P
            cons.append(0.5 * (D + D.T) << 0)
        feas = cp.Problem(cp.Minimize(0), cons)
        for _ in range(sharpen):
            c.value = 0.5 * (lo + hi)
            _solve(feas, cp)
            cand = None if P.value is None else 0.5 * (P.value + P.value.T)
            cc = None if cand is None else certificate_check(Ms, cand)
            if cc is not None and cc["valid"] and max(cc["contraction_per_step"]) < \
                    max(chk["contraction_per_step"]):
                best, chk, hi = cand, cc, c.value
            else:
                lo = c.value
    return {"found": chk["valid"], "P": best, "check": chk, "status": prob.status}


def _mode_lyapunov(M: np.ndarray) -> np.ndarray:
    from scipy.linalg import solve_discrete_lyapunov

    P = solve_discrete_lyapunov(M.T, np.eye(M.shape[0]))  # M' P M - P = -I
    return 0.5 * (P + P.T)


def _schur(Ms: Sequence[np.ndarray]) -> list[float]:
    return [float(np.max(np.abs(np.linalg.eigvals(M)))) for M in Ms]


def dwell_time_lyapunov(Ms: Sequence[np.ndarray]) -> dict:
    """The closed-form dwell bound ``D > ln(mu) / ln(1/lambda)`` from the modes' own
    Lyapunov functions (``M_q' P_q M_q - P_q = -I``); see the module docstring."""
    rad = _schur(Ms)
    if max(rad) >= 1.0:
        return {"steps": None, "lambda": None, "mu": None,
                "reason": f"a mode is not Schur stable (spectral radii {rad})."}
    Ps = [_mode_lyapunov(M) for M in Ms]
    lam, mu = 0.0, 1.0
    for q, (M, Pq) in enumerate(zip(Ms, Ps, strict=True)):
        Li = np.linalg.inv(np.linalg.cholesky(Pq))
        lam = max(lam, float(np.linalg.eigvalsh(Li @ M.T @ Pq @ M @ Li.T)[-1]))
        for r, Pr in enumerate(Ps):
            if r != q:
                mu = max(mu, float(np.linalg.eigvalsh(Li @ Pr @ Li.T)[-1]))
    steps = math.floor(math.log(mu) / -math.log(lam)) + 1
    return {"steps": steps, "lambda": lam, "mu": mu,
            "reason": f"mu lambda^D < 1 with mu = {mu:.4g}, lambda = {lam:.6g}"}


def _gc_feasible(Ms: Sequence[np.ndarray], D: int, cp) -> tuple[bool, list | None]:
    N = Ms[0].shape[0]
    Ps = [cp.Variable((N, N), symmetric=True) for _ in Ms]
    cons, MD = [], [np.linalg.matrix_power(M, D) for M in Ms]
    for q, M in enumerate(Ms):
        cons.append(Ps[q] >> np.eye(N))
        cons.append(Ps[q] << 1e6 * np.eye(N))
        E = M.T @ Ps[q] @ M - Ps[q]
        cons.append(0.5 * (E + E.T) << -1e-6 * np.eye(N))
        for r in range(len(Ms)):
            if r != q:
                F = MD[q].T @ Ps[r] @ MD[q] - Ps[q]
                cons.append(0.5 * (F + F.T) << -1e-6 * np.eye(N))
    prob = cp.Problem(cp.Minimize(0), cons)
    _solve(prob, cp)
    if any(P.value is None for P in Ps):
        return False, None
    Pv = [0.5 * (P.value + P.value.T) for P in Ps]
    return _gc_check(Ms, Pv, D), Pv


def _gc_check(Ms, Ps, D) -> bool:
    """Eigenvalue check of the Geromel-Colaneri inequalities (independent of the solver)."""
    for q, M in enumerate(Ms):
        MD = np.linalg.matrix_power(M, D)
        if np.linalg.eigvalsh(Ps[q])[0] <= 0:
            return False
        mats = [M.T @ Ps[q] @ M - Ps[q]] + [MD.T @ Ps[r] @ MD - Ps[q]
                                            for r in range(len(Ms)) if r != q]
        if any(np.linalg.eigvalsh(0.5 * (E + E.T))[-1] >= 0 for E in mats):
            return False
    return True


def dwell_time_lmi(Ms: Sequence[np.ndarray], max_steps: int = 1000) -> dict:
    """The least dwell D (steps) for which the Geromel-Colaneri LMI is feasible, by
    bisection on ``[1, max_steps]``; ``steps`` is None when even ``max_steps`` fails.
    The certificate ``P_q`` of the returned D is checked by eigenvalues."""
    cp = _cvxpy()
    if max(_schur(Ms)) >= 1.0:
        return {"steps": None, "P": None, "reason": "a mode is not Schur stable."}
    ok, P = _gc_feasible(Ms, max_steps, cp)
    if not ok:
        return {"steps": None, "P": None, "reason": f"infeasible up to D = {max_steps} steps."}
    lo, hi, best = 0, max_steps, P  # lo infeasible (D = 0 is arbitrary switching), hi feasible
    while hi - lo > 1:
        mid = (lo + hi) // 2
        ok, P = _gc_feasible(Ms, mid, cp)
        if ok:
            hi, best = mid, P
        else:
            lo = mid
    return {"steps": hi, "P": best, "reason": "Geromel-Colaneri LMI feasible (eigenvalue-checked)"}


def analyze_switching(Ms: dict[str, np.ndarray], *, dwell_steps: int | None = None,
                      max_steps: int = 1000) -> dict:
    """Stability of ``s+ = M_q s`` under arbitrary switching, else the minimum dwell.

    Parameters
    ----------
    Ms : dict name -> (N, N) matrix
    dwell_steps : int, optional
        The dwell the switching logic enforces (steps); the result says whether it is
        covered.

    Returns
    -------
    dict
        ``spectral_radius`` per mode, ``common`` (:func:`common_quadratic_lyapunov`),
        ``dwell_lmi`` and ``dwell_lyapunov`` (only when there is no common function),
        ``min_dwell_steps`` (0 = arbitrary switching), ``covered`` and a ``statement``.
    """
    names, mats = list(Ms), list(Ms.values())
    rad = dict(zip(names, _schur(mats), strict=True))
    out: dict = {"modes": names, "spectral_radius": rad, "dwell_steps": dwell_steps}
    if max(rad.values()) >= 1.0:
        bad = [k for k, v in rad.items() if v >= 1.0]
        out.update(common=None, dwell_lmi=None, dwell_lyapunov=None, min_dwell_steps=None,
                   covered=False, statement=f"mode(s) {bad} are not Schur stable on their own "
                                            f"(spectral radius {[rad[k] for k in bad]}): no "
                                            f"switching rule can rely on them.")
        return out
    common = common_quadratic_lyapunov(mats)
    out["common"] = common
    if common["found"]:
        chk = common["check"]
        out.update(dwell_lmi=None, dwell_lyapunov=dwell_time_lyapunov(mats), min_dwell_steps=0,
                   covered=True,
                   statement=f"A common quadratic Lyapunov function V = s' P s exists for "
                             f"{' and '.join(names)}: max eig(M_q' P M_q - P) / max eig(P) = "
                             f"{max(chk['max_eig_difference_rel']):.3g} < 0 (eigenvalue-"
                             f"checked; V shrinks at least by the factor "
                             f"{max(chk['contraction_per_step']):.6f} per step), so the loop is "
                             f"stable under arbitrary switching: any hysteresis and dwell, "
                             f"including none, is covered.")
        return out
    lmi = dwell_time_lmi(mats, max_steps)
    lyap = dwell_time_lyapunov(mats)
    cands = [d["steps"] for d in (lmi, lyap) if d["steps"] is not None]
    need = min(cands) if cands else None
    covered = need is not None and dwell_steps is not None and dwell_steps >= need
    have = "" if dwell_steps is None else (
        f" The switching logic's dwell of {dwell_steps} steps is "
        f"{'covered' if covered else 'NOT covered'}.")
    out.update(dwell_lmi=lmi, dwell_lyapunov=lyap, min_dwell_steps=need, covered=covered,
               statement=f"No common quadratic Lyapunov function was found for "
                         f"{' and '.join(names)} (solver status {common['status']}). A dwell "
                         f"of at least {need} steps in each mode guarantees stability "
                         f"(Geromel-Colaneri LMI: {lmi['steps']}; mode-Lyapunov bound "
                         f"mu lambda^D < 1: {lyap['steps']}).{have}")
    return out
