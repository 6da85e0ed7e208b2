"""Stability of the formation error dynamics (D9; eqs. 48-57).

With e the stacked formation errors and G the matrix of eq. (21), the
closed-loop error obeys ``d/dt [e; e'] = A_HS [e; e']`` with
``A_HS = [[0, I], [-k1 G, -k2 G]]`` (eq. 55; Kronecker with I3 in 3-D).
Each eigenvalue ``s`` of A_HS solves ``s^2 + k2 mu s + k1 mu = 0`` for an
eigenvalue ``mu`` of G. P comes from python-control: ``control.lyap(A, Q)``
solves ``A X + X A' + Q = 0``, so we pass ``A_HS'`` to get
``A_HS' P + P A_HS = -Q``.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import Sequence

import numpy as np

from automaton.exceptions import ParameterError
from automaton.validate import nonnegative_float, positive_float

from .graph import Topology

__all__ = ["a_hs", "gain_condition", "StabilityResult", "analyze", "common_lyapunov",
           "sensing_subtopologies"]


def a_hs(G: np.ndarray, k1: float, k2: float, dim: int = 1) -> np.ndarray:
    """``[[0, I], [-k1 G, -k2 G]]`` (kron I_dim)."""
    G = np.asarray(G, dtype=float)
    n = G.shape[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-k1 * G, -k2 * G]])
    return np.kron(A, np.eye(dim)) if dim > 1 else A


def gain_condition(G: np.ndarray, k1: float, k2: float) -> tuple[bool, float]:
    """For G with eigenvalues mu in the open right half-plane, A_HS is Hurwitz
    iff ``k2^2 / k1 > max_mu Im(mu)^2 / (Re(mu) |mu|^2)`` (the roots of
    ``s^2 + k2 mu s + k1 mu``; for real mu the bound is 0). Returns
    ``(holds, bound)``."""
    mu = np.linalg.eigvals(np.asarray(G, dtype=float))
    if np.any(mu.real <= 0):
        return False, np.inf
    bound = float(np.max(mu.imag ** 2 / (mu.real * np.abs(mu) ** 2)))
    return bool(k1 > 0 and k2 ** 2 / k1 > bound), bound


@dataclass
class StabilityResult:
    """Everything the stability report says, as numbers."""

    topology: Topology
    k1: float
    k2: float
    dim: int
    eig_G: np.ndarray
    G_condition_holds: bool
    A: np.ndarray
    eig_A: np.ndarray
    hurwitz: bool
    max_real_part: float
    P: np.ndarray | None
    residual: float | None
    decay_rate_bound: float | None
    gain_bound: float | None
    gain_condition_holds: bool | None
    verdict: str

    def to_json(self) -> dict:
        t = self.topology
        pair = lambda z: [[float(v.real), float(v.imag)] for v in z]  # noqa: E731
        lyap = None
        if self.P is not None:
            ev = np.linalg.eigvalsh(self.P)
            lyap = {"P_min_eig": float(ev[0]), "P_max_eig": float(ev[-1]),
                    "residual": self.residual, "decay_rate_bound": self.decay_rate_bound,
                    "Q": "identity"}
        return {"topology": t.name, "agents": t.n, "leaders": t.leaders,
                "pinning": t.pinning.tolist(), "directed": t.directed, "k1": self.k1,
                "k2": self.k2, "dim": self.dim, "G": t.G.tolist(), "eig_G": pair(self.eig_G),
                "G_condition_holds": self.G_condition_holds, "isolated": t.isolated(),
                "unreached": t.unreached(), "eig_A_HS": pair(self.eig_A),
                "hurwitz": self.hurwitz, "max_real_part": self.max_real_part,
                "gain_condition": None if self.gain_bound is None else
                {"k2_sq_over_k1": self.k2 ** 2 / self.k1 if self.k1 else None,
                 "bound": self.gain_bound, "holds": self.gain_condition_holds},
                "lyapunov": lyap, "verdict": self.verdict}


def analyze(topology: Topology, k1: float, k2: float, *, dim: int = 1,
            tol: float = 1e-9) -> StabilityResult:
    """Hurwitz test of A_HS, Lyapunov P with its residual, and a verdict.

    ``Q = I``. ``residual`` is ``||A' P + P A + Q||_F / ||Q||_F``;
    ``decay_rate_bound = lambda_min(Q) / (2 lambda_max(P))`` bounds the decay
    rate of ``||e||`` from below (V' <= -(lambda_min Q / lambda_max P) V).
    """
    import control

    k1 = positive_float("k1", k1)
    k2 = nonnegative_float("k2", k2)
    if dim not in (1, 3):
        raise ParameterError(f"`dim` must be 1 (per axis) or 3; got {dim!r}.")
    G = topology.G
    eig_G = np.linalg.eigvals(G)
    eig_G = eig_G[np.lexsort((eig_G.imag, eig_G.real))]
    cond = topology.condition_holds()
    A = a_hs(G, k1, k2, dim)
    eig_A = np.linalg.eigvals(A)
    eig_A = eig_A[np.lexsort((eig_A.imag, eig_A.real))]
    max_re = float(np.max(eig_A.real))
    hurwitz = max_re < -tol
    P = residual = decay = None
    if hurwitz:
        Q = np.eye(A.shape[0])
        P = np.asarray(control.lyap(A.T, Q))
        P = 0.5 * (P + P.T)
        residual = float(np.linalg.norm(A.T @ P + P @ A + Q) / np.linalg.norm(Q))
        decay = float(1.0 / (2.0 * np.max(np.linalg.eigvalsh(P))))
    gb = gh = None
    if topology.directed:
        gh, gb = gain_condition(G, k1, k2)
    verdict = _verdict(topology, k1, k2, cond, hurwitz, max_re, P, eig_A, gh, gb, tol)
    return StabilityResult(topology, k1, k2, dim, eig_G, cond, A, eig_A, hurwitz, max_re, P,
                           residual, decay, gb, gh, verdict)


def _verdict(t: Topology, k1, k2, cond, hurwitz, max_re, P, eig_A, gh, gb, tol) -> str:
    parts = []
    if not t.leaders:
        parts.append("The graph has no leader, so G is singular (Assumption 4 fails).")
    elif t.unreached():
        parts.append(f"No leader reaches agent(s) {t.unreached()}, so G is singular "
                     f"(Assumption 4 fails).")
    elif cond:
        kind = "has its spectrum in the open right half-plane" if t.directed else \
            "is positive definite"
        parts.append(f"G {kind} (Assumption 4 holds).")
    else:
        parts.append("G does not satisfy Assumption 4.")
    if hurwitz:
        ev = np.linalg.eigvalsh(P)
        parts.append(f"A_HS is Hurwitz: the slowest error mode decays as exp({max_re:.4g} t). "
                     f"The Lyapunov matrix P (A_HS' P + P A_HS = -I) is positive definite "
                     f"(eigenvalues {ev[0]:.4g} to {ev[-1]:.4g}), so V = e' P e is a quadratic "
                     f"Lyapunov function for this topology and gains: STABLE.")
    else:
        on_axis = np.sum(np.abs(eig_A.real) <= tol)
        if on_axis and max_re <= tol:
            parts.append(f"A_HS is NOT Hurwitz: {on_axis} eigenvalue(s) lie on the imaginary "
                         f"axis (max real part {max_re:.3g}); the errors do not decay "
                         f"(k2 = {k2:g} gives no damping when it is 0): NOT asymptotically "
                         f"stable.")
        else:
            parts.append(f"A_HS is NOT Hurwitz: max real part {max_re:.4g} > 0: UNSTABLE.")
    if gb is not None:
        rel = ">" if gh else "<="
        parts.append(f"Directed gain condition: k2^2/k1 = {k2 ** 2 / k1:.4g} {rel} "
                     f"{gb:.4g} = max Im(mu)^2/(Re(mu)|mu|^2).")
    return " ".join(parts)


def sensing_subtopologies(base: Topology, max_edges: int = 14) -> list[Topology]:
    """Every topology a sensing range can make of ``base``: each subset of its
    (undirected) edges for which Assumption 4 still holds."""
    A = base.adjacency
    pairs = sorted({(min(i, j), max(i, j)) for i, j in base.edge_set()})
    if len(pairs) > max_edges:
        raise ParameterError(f"`base` has {len(pairs)} edges; enumerating 2^{len(pairs)} "
                             f"subsets exceeds max_edges = {max_edges}.")
    out = []
    for r in range(len(pairs), 0, -1):
        for keep in combinations(pairs, r):
            M = np.zeros_like(A)
            for i, j in keep:
                M[i, j], M[j, i] = A[i, j], A[j, i]
            t = base.with_adjacency(M, f"{base.name}[{len(keep)} edges]")
            if not t.unreached() and t.condition_holds():
                out.append(t)
    return out


def common_lyapunov(As: Sequence[np.ndarray], *, margin: float = 1e-6) -> dict:
    """Search a common quadratic Lyapunov function ``P`` with ``P >= I`` and
    ``A_i' P + P A_i <= -margin I`` for all i (an SDP; needs cvxpy).

    Returns a dict with ``found``, ``P`` (or None), ``max_eig`` (the largest
    eigenvalue of any ``A_i' P + P A_i``), ``status`` and a ``statement``.
    """
    try:
        import cvxpy as cp
    except ImportError:  # pragma: no cover - depends on the environment
        raise ParameterError("common_lyapunov needs cvxpy: pip install 'hycosim[lmi]'") from None
    n = As[0].shape[0]
    P = cp.Variable((n, n), symmetric=True)
    t = cp.Variable()
    cons = [P >> np.eye(n)]
    for A in As:
        M = A.T @ P + P @ A
        cons.append(0.5 * (M + M.T) << t * np.eye(n))
    prob = cp.Problem(cp.Minimize(t), cons + [cp.trace(P) <= 1e4 * n])
    import warnings

    with warnings.catch_warnings():
        # "inaccurate" solutions are checked below by eigenvalues, independently of the solver.
        warnings.simplefilter("ignore", UserWarning)
        try:
            prob.solve(solver=cp.CLARABEL)
        except Exception:  # pragma: no cover - solver availability
            prob.solve()
    status = prob.status
    if P.value is None:
        return {"found": False, "P": None, "max_eig": None, "status": status,
                "statement": f"no common quadratic Lyapunov function was found (solver status "
                             f"{status})."}
    Pv = 0.5 * (P.value + P.value.T)
    worst = max(float(np.max(np.linalg.eigvalsh(A.T @ Pv + Pv @ A))) for A in As)
    found = worst < -margin and float(np.min(np.linalg.eigvalsh(Pv))) > 0
    if found:
        stmt = (f"a common quadratic Lyapunov function exists for all {len(As)} topologies: "
                f"max eigenvalue of A_i' P + P A_i is {worst:.3g} < 0.")
    else:
        stmt = (f"no common quadratic Lyapunov function was found for the {len(As)} topologies "
                f"(best max eigenvalue of A_i' P + P A_i is {worst:.3g} >= 0 with P >= I and "
                f"trace P <= {1e4 * n:g}); stability under arbitrary switching is not shown.")
    return {"found": bool(found), "P": Pv, "max_eig": worst, "status": status,
            "statement": stmt}
