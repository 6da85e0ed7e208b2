"""Stability of the formation error dynamics (D9; eqs. 48-57).

With e the stacked formation errors of one translational axis and G the
matrix of eq. (21), the closed loop obeys ``d/dt [e; e'] = A_HS [e; e']`` with
``A_HS = [[0, I], [-k1 G, -k2 G]]`` (eq. 55). The three axes are decoupled and
identical (the 3-D matrix is ``A_HS kron I3``), so everything here is per axis.

Each eigenvalue ``s`` of A_HS solves ``s^2 + k2 mu s + k1 mu = 0`` for an
eigenvalue ``mu`` of G (block-triangularise A_HS with the Schur vectors of G),
so the spectrum of G is enough for the poles, the gain map and the modes; only
the Lyapunov matrix P needs A_HS itself. P comes from python-control:
``control.lyap(A, Q)`` solves ``A X + X A' + Q = 0``, so we pass ``A_HS'`` to get
``A_HS' P + P A_HS = -Q``.

Settling is not an eigenvalue property when A_HS is non-normal: a directed chain
(a platoon) makes G, and so A_HS, defective, and transients grow through the
chain before they decay, so ``4 / sigma`` understates the settling time (2.5
times for a 4-chain). :func:`settling_time` therefore reads it off the matrix
exponential: the time after which ``||e^(A_HS t)||_2``, the largest error at t
over all unit initial errors, stays at or below 2 %. Up to :data:`EXPM_LIMIT`
agents it is computed on a fine grid and refined by bisection; above, the
Lyapunov bound ``||e^(A t)|| <= sqrt(cond P) exp(-t / (2 lambda_max P))`` gives an
upper bound (stated as such).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.validate import nonnegative_float, positive_float

from .graph import Topology

__all__ = [
    "DENSE_LIMIT",
    "EXPM_LIMIT",
    "SENSING_MAX_EDGES",
    "StabilityResult",
    "a_hs",
    "analyze",
    "common_lyapunov",
    "describe_mode",
    "gain_bound",
    "gain_condition",
    "gain_map",
    "mode_table",
    "poles",
    "root_locus",
    "sensing_subtopologies",
    "settling_time",
]

#: Above this many agents the report has no dense A_HS, no Lyapunov matrix P and no
#: printed G: a 2N x 2N Lyapunov solve is O(N^3) in time and O(N^2) in memory. The
#: poles, modes and gain map (from the spectrum of G) are always there.
DENSE_LIMIT = 200
#: Up to this many agents the settling time comes from the matrix exponential on a grid
#: (a 2N x 2N product per grid point, well under a second); above it, from the Lyapunov
#: bound.
EXPM_LIMIT = 30
#: The sensing-range LMI enumerates every subset of the graph's edges: 2^10 - 1 = 1023 at most.
SENSING_MAX_EDGES = 10


def a_hs(G: np.ndarray, k1: float, k2: float, dim: int = 1) -> np.ndarray:
    """``[[0, I], [-k1 G, -k2 G]]`` (kron I_dim)."""
    G = np.asarray(G, dtype=float)
    n = G.shape[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-k1 * G, -k2 * G]])
    return np.kron(A, np.eye(dim)) if dim > 1 else A


def poles(mu: np.ndarray, k1: float, k2: float) -> np.ndarray:
    """The two roots of ``s^2 + k2 mu s + k1 mu = 0`` per eigenvalue ``mu`` of G,
    shape (len(mu), 2), the slower root (larger real part) first. Computed
    without cancellation (the larger root from the formula, the other by Vieta)."""
    mu = np.asarray(mu, dtype=complex)
    b, c = k2 * mu, k1 * mu
    sq = np.sqrt(b * b - 4.0 * c)
    sq = np.where((np.conj(b) * sq).real >= 0, sq, -sq)
    q = -0.5 * (b + sq)
    with np.errstate(divide="ignore", invalid="ignore"):
        other = np.where(q != 0, c / np.where(q != 0, q, 1.0), 0.0)
    s = np.stack([q, other], axis=1)
    swap = s[:, 1].real > s[:, 0].real
    s[swap] = s[swap][:, ::-1]
    return s


def gain_bound(mu: np.ndarray) -> float:
    """``max_mu Im(mu)^2 / (Re(mu) |mu|^2)``: A_HS is Hurwitz iff ``k2^2 / k1`` exceeds
    it (for k1 > 0, k2 > 0 and every Re(mu) > 0); 0 for a real spectrum, inf when some
    Re(mu) <= 0 (no gains work)."""
    mu = np.asarray(mu, dtype=complex)
    if np.any(mu.real <= 0):
        return math.inf
    return float(np.max(mu.imag ** 2 / (mu.real * np.abs(mu) ** 2)))


def gain_condition(G: np.ndarray, k1: float, k2: float) -> tuple[bool, float]:
    """For G with eigenvalues mu in the open right half-plane, A_HS is Hurwitz
    iff ``k2^2 / k1 > max_mu Im(mu)^2 / (Re(mu) |mu|^2)`` (Routh-Hurwitz for the
    complex quadratic ``s^2 + k2 mu s + k1 mu``; for real mu the bound is 0).
    Returns ``(holds, bound)``."""
    bound = gain_bound(np.linalg.eigvals(np.asarray(G, dtype=float)))
    return bool(k1 > 0 and k2 > 0 and k2 ** 2 / k1 > bound), bound


def gain_map(mu: np.ndarray, k1_values: np.ndarray, k2_values: np.ndarray) -> dict:
    """The stable region in the (k1, k2) plane.

    Returns ``bound`` (see :func:`gain_bound`), the analytic boundary
    ``k2 = sqrt(bound k1)`` over ``k1_values`` and, for the grid
    ``k1_values x k2_values``, the largest real part of the A_HS poles
    (``max_real[i, j]`` at ``k2_values[i], k1_values[j]``), which the boundary must
    separate into negative (stable) and non-negative.
    """
    mu = np.asarray(mu, dtype=complex)
    k1v, k2v = np.asarray(k1_values, float), np.asarray(k2_values, float)
    b = gain_bound(mu)
    uniq = _distinct(mu)[0]
    worst = np.empty((k2v.size, k1v.size))
    for j, k1 in enumerate(k1v):
        for i, k2 in enumerate(k2v):
            worst[i, j] = poles(uniq, k1, k2)[:, 0].real.max()
    boundary = np.sqrt(b * k1v) if math.isfinite(b) else np.full(k1v.size, np.inf)
    return {"bound": b, "k1": k1v, "k2": k2v, "boundary_k2": boundary, "max_real": worst}


def root_locus(mu: np.ndarray, k1: float, k2_values: np.ndarray) -> np.ndarray:
    """The A_HS poles for each ``k2`` of ``k2_values``: shape (len(k2_values), distinct mu, 2)."""
    uniq = _distinct(np.asarray(mu, complex))[0]
    return np.array([poles(uniq, k1, k2) for k2 in np.asarray(k2_values, float)])


def _distinct(mu: np.ndarray, rtol: float = 1e-8) -> tuple[np.ndarray, np.ndarray]:
    """Distinct eigenvalues (within ``rtol`` of the spectral radius) and multiplicities."""
    scale = max(1.0, float(np.abs(mu).max())) * rtol
    key = np.round(mu.real / scale) + 1j * np.round(mu.imag / scale)
    _, first, counts = np.unique(key, return_index=True, return_counts=True)
    order = np.lexsort((mu[first].imag, mu[first].real))
    return mu[first][order], counts[order]


def mode_table(mu: np.ndarray, k1: float, k2: float) -> list[dict]:
    """Per distinct eigenvalue mu of G: its multiplicity, the two A_HS poles, the
    decay rate ``sigma = -max Re(s)``, time constant ``1/sigma``, ``4/sigma`` (the
    mode's own 2 % settling estimate, ``settling_time_2pct``; the settling of the whole
    A_HS, which non-normality lengthens, is :func:`settling_time`'s), natural frequency
    and damping ratio. For real mu these are the
    second-order ``omega_n = sqrt(k1 mu)``, ``zeta = k2 sqrt(mu / k1) / 2``; for complex
    mu those of the slower pole (``omega_n = |s|``, ``zeta = -Re(s) / |s|``).
    Sorted slowest first."""
    uniq, mult = _distinct(np.asarray(mu, complex))
    rows: list[dict] = []
    for m_, k in zip(uniq, mult, strict=True):
        s = poles(np.array([m_]), k1, k2)[0]
        real = abs(m_.imag) <= 1e-12 * max(1.0, abs(m_))
        if real:
            wn = math.sqrt(k1 * m_.real) if m_.real > 0 else 0.0
            zeta = 0.5 * k2 * math.sqrt(m_.real / k1) if m_.real > 0 else 0.0
        else:
            wn = float(abs(s[0]))
            zeta = float(-s[0].real / wn) if wn > 0 else 0.0
        sigma = float(-s[0].real)
        rows.append({"mu": [float(m_.real), float(m_.imag)], "multiplicity": int(k),
                     "poles": [[float(z.real), float(z.imag)] for z in s],
                     "decay_rate": sigma,
                     "time_constant": 1.0 / sigma if sigma > 0 else math.inf,
                     "settling_time_2pct": 4.0 / sigma if sigma > 0 else math.inf,
                     "natural_frequency": wn, "damping_ratio": zeta,
                     "second_order": bool(real)})
    rows.sort(key=lambda r: (r["decay_rate"], r["mu"][0], r["mu"][1]))  # slowest first
    return rows


def settling_time(A: np.ndarray, P: np.ndarray | None = None, fraction: float = 0.02, *,
                  exact: bool = True, sigma: float | None = None,
                  max_steps: int = 4000) -> dict:
    """When ``||e^(A t)||_2`` falls to ``fraction`` for good, for a Hurwitz ``A``.

    Parameters
    ----------
    A : (n, n) array
        A Hurwitz matrix (A_HS).
    P : (n, n) array, optional
        The solution of ``A' P + P A = -I``: its bound ``sqrt(cond P) exp(-t / (2
        lambda_max P))`` on the norm fixes the horizon beyond which the norm cannot
        come back above ``fraction``.
    fraction : float
        0.02 for the 2 % settling time.
    exact : bool
        False: only the Lyapunov bound (needs ``P``), for large ``A``.
    sigma : float, optional
        The decay rate ``-max Re eig(A)`` when known exactly (``eigvals`` scatters a
        defective eigenvalue over a circle of radius ~ eps^(1/k)).

    Returns
    -------
    dict
        ``time_s`` (the last crossing of ``fraction`` on a grid of step
        ``min(1/sigma, pi/omega)/64``, refined by bisection to 1e-9 relative; None
        when not ``exact``), ``bound_s`` (from the Lyapunov bound, None without
        ``P``), ``eigen_estimate_s`` (``ln(1/fraction)/sigma``, what the slowest
        eigenvalue alone says), ``peak_gain`` and ``peak_t_s`` (the largest norm and
        when), ``method``.
    """
    import scipy.linalg as sl

    A = np.asarray(A, dtype=float)
    ev = np.linalg.eigvals(A)
    sigma = float(-ev.real.max()) if sigma is None else float(sigma)
    if sigma <= 0:
        raise ParameterError(f"`A` must be Hurwitz for a settling time; got max Re "
                             f"{-sigma:.4g}.")
    out: dict = {"fraction": fraction, "eigen_estimate_s": math.log(1 / fraction) / sigma,
           "bound_s": None, "time_s": None, "peak_gain": None, "peak_t_s": None,
           "method": "Lyapunov bound"}
    horizon = 60.0 / sigma
    if P is not None:
        lam = np.linalg.eigvalsh(P)
        out["bound_s"] = float(max(0.0, 2 * lam[-1] * math.log(math.sqrt(lam[-1] / lam[0])
                                                                / fraction)))
        horizon = out["bound_s"]
    if not exact:
        return out
    omega = float(np.abs(ev.imag).max())
    h = min(1.0 / sigma, math.pi / omega if omega > 0 else math.inf) / 64.0
    steps = max(1, min(max_steps, math.ceil(horizon / h)))
    h = max(h, horizon / steps)
    E, M = sl.expm(A * h), np.eye(A.shape[0])
    powers = np.empty((steps + 1, *A.shape))
    for k in range(steps + 1):
        powers[k] = M
        M = M @ E
    # The Frobenius norm bounds the 2-norm from above and is cheap: the last 2-norm
    # crossing lies at or before the last Frobenius one; walk back from there.
    frob = np.sqrt(np.einsum("kij,kij->k", powers, powers))
    k = int(np.nonzero(frob > fraction)[0][-1]) if np.any(frob > fraction) else -1
    while k >= 0 and np.linalg.norm(powers[k], 2) <= fraction:
        k -= 1
    norms = np.linalg.norm(powers[:: max(1, steps // 400)], 2, axis=(1, 2))
    if k < 0:
        t = 0.0
    else:  # the crossing lies in (k h, (k + 1) h]: bisect on the exact exponential
        lo, hi = k * h, (k + 1) * h
        while hi - lo > 1e-9 * max(hi, 1e-12):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if np.linalg.norm(sl.expm(A * mid), 2) > fraction else (lo, mid)
        t = hi
    j = int(np.argmax(norms))  # on every (steps // 400)-th sample: the peak to a few %
    out.update(time_s=float(t), peak_gain=float(norms[j]),
               peak_t_s=float(j * max(1, steps // 400) * h), method="matrix exponential")
    return out


def _spectrum(topology: Topology) -> np.ndarray:
    """eig(G); exact (the diagonal of G) for a directed acyclic information graph, whose
    G is triangular in a topological order: ``eigvals`` would scatter a defective
    eigenvalue over a circle of radius ~ eps^(1/k)."""
    A = topology.adjacency
    if topology.directed and not np.any((A != 0) & (A.T != 0)):
        import networkx as nx
        import scipy.sparse as sp

        g = nx.from_scipy_sparse_array(sp.csr_matrix(A.T), create_using=nx.DiGraph)
        if nx.is_directed_acyclic_graph(g):
            d = np.sort(np.diag(topology.G))
            return d.astype(complex)
    return topology.spectrum()


@dataclass
class StabilityResult:
    """Everything the stability report says, as numbers (per translational axis)."""

    topology: Topology
    k1: float
    k2: float
    dim: int
    eig_G: np.ndarray
    G_condition_holds: bool
    A: np.ndarray | None
    eig_A: np.ndarray
    hurwitz: bool
    max_real_part: float
    P: np.ndarray | None
    residual: float | None
    decay_rate_bound: float | None
    gain_bound: float | None
    gain_condition_holds: bool | None
    verdict: str
    modes: list[dict] = field(default_factory=list)
    dense: bool = True
    slowest_agents: list[str] | None = None
    settling: dict | None = None  #: :func:`settling_time` of A_HS (None unless Hurwitz, dense)

    @property
    def slowest(self) -> dict:
        return self.modes[0]

    def to_json(self) -> dict:
        t = self.topology
        pair = lambda z: [[float(v.real), float(v.imag)] for v in z]
        lyap = None
        if self.P is not None:
            ev = np.linalg.eigvalsh(self.P)
            lyap = {"P_min_eig": float(ev[0]), "P_max_eig": float(ev[-1]),
                    "residual": self.residual, "decay_rate_bound": self.decay_rate_bound,
                    "Q": "identity", "P": self.P.tolist()}
        return {"topology": t.name, "agents": t.n, "ids": list(t.ids), "labels": list(t.labels),
                "leaders": t.leaders, "leader_ids": t.leader_ids,
                "pinning": t.pinning.tolist(), "directed": t.directed, "edges": t.n_edges(),
                "k1": self.k1, "k2": self.k2, "dim": self.dim, "per_axis": True,
                "G": t.G.tolist() if self.dense else None, "eig_G": pair(self.eig_G),
                "G_condition_holds": self.G_condition_holds, "isolated": t.isolated(),
                "unreached": t.unreached(), "eig_A_HS": pair(self.eig_A),
                "hurwitz": self.hurwitz, "max_real_part": self.max_real_part,
                "gain_condition": None if self.gain_bound is None else
                {"k2_sq_over_k1": self.k2 ** 2 / self.k1, "bound": _num(self.gain_bound),
                 "holds": self.gain_condition_holds},
                "modes": [{k: _num(v) for k, v in m.items()} for m in self.modes],
                "slowest_mode": {k: _num(v) for k, v in self.slowest.items()},
                "slowest_agents": self.slowest_agents,
                "dense": self.dense, "dense_limit": DENSE_LIMIT,
                "lyapunov": lyap, "settling": self.settling, "verdict": self.verdict}


def _num(v):
    """JSON has no inf: write it as the string 'inf'."""
    return "inf" if isinstance(v, float) and math.isinf(v) else v


def analyze(topology: Topology, k1: float, k2: float, *, dim: int = 1, tol: float = 1e-9,
            dense_limit: int = DENSE_LIMIT) -> StabilityResult:
    """Hurwitz test of A_HS, its modes, Lyapunov P with its residual, and a verdict.

    The poles come from the spectrum of G (:func:`poles`), for any N. Up to
    ``dense_limit`` agents A_HS is also formed, ``Q = I``, P solved, and
    ``residual = ||A' P + P A + Q||_F / ||Q||_F``; ``decay_rate_bound =
    lambda_min(Q) / (2 lambda_max(P))`` bounds the decay rate of ``||e||`` from below
    (V' <= -(lambda_min Q / lambda_max P) V).
    """
    k1 = positive_float("k1", k1)
    k2 = nonnegative_float("k2", k2)
    if dim not in (1, 3):
        raise ParameterError(f"`dim` must be 1 (per axis) or 3; got {dim!r}.")
    n = topology.n
    dense = n <= dense_limit
    eig_G = _spectrum(topology)
    cond = bool(eig_G.real.min() > 1e-10)
    s = poles(eig_G, k1, k2)
    eig_A = np.repeat(s.ravel(), dim)
    eig_A = eig_A[np.lexsort((eig_A.imag, eig_A.real))]
    max_re = float(np.max(eig_A.real))
    hurwitz = max_re < -tol
    modes = mode_table(eig_G, k1, k2)
    A = a_hs(topology.G, k1, k2, dim) if dense else None
    P = residual = decay = settling = None
    if hurwitz and A is not None:
        import control

        Q = np.eye(A.shape[0])
        P = np.asarray(control.lyap(A.T, Q))
        P = 0.5 * (P + P.T)
        residual = float(np.linalg.norm(A.T @ P + P @ A + Q) / np.linalg.norm(Q))
        decay = float(1.0 / (2.0 * np.max(np.linalg.eigvalsh(P))))
        # the norm of e^((A kron I3) t) is that of e^(A t): one axis is enough
        settling = settling_time(A if dim == 1 else a_hs(topology.G, k1, k2),
                                 P if dim == 1 else None, exact=n <= EXPM_LIMIT or dim != 1,
                                 sigma=-max_re)
    gb = gh = None
    if topology.directed:
        gb = gain_bound(eig_G)
        gh = bool(k2 > 0 and k2 ** 2 / k1 > gb)
    where = _slowest_agents(topology, modes[0]["mu"]) if dense and cond else None
    verdict = _verdict(topology, k1, k2, cond, hurwitz, max_re, P, eig_A, gh, gb, tol, modes[0])
    return StabilityResult(topology, k1, k2, dim, eig_G, cond, A, eig_A, hurwitz, max_re, P,
                           residual, decay, gb, gh, verdict, modes, dense, where, settling)


def _slowest_agents(t: Topology, mu: list[float], top: int = 3) -> list[str]:
    """The ids of the agents on which the eigenvector of the slowest mu is largest."""
    w, V = np.linalg.eig(t.G)
    k = int(np.argmin(np.abs(w - complex(*mu))))
    v = np.abs(V[:, k])
    return [t.ids[i] for i in np.argsort(-v, kind="stable")[:min(top, t.n)]]


def describe_mode(m: dict) -> str:
    """One line on a mode of :func:`mode_table`."""
    mu = complex(*m["mu"])
    mu_s = f"{mu.real:.4g}" if m["second_order"] else f"{mu.real:.4g}{mu.imag:+.4g}j"
    mult = f" (multiplicity {m['multiplicity']})" if m["multiplicity"] > 1 else ""
    rate = (f"decay rate {m['decay_rate']:.4g} /s (time constant {m['time_constant']:.4g} s, "
            f"4/sigma {m['settling_time_2pct']:.4g} s)" if m["decay_rate"] > 0 else
            f"GROWTH rate {-m['decay_rate']:.4g} /s (unstable)" if m["decay_rate"] < 0 else
            "no decay (on the imaginary axis)")
    return (f"mu = {mu_s}{mult}: {rate}, natural frequency {m['natural_frequency']:.4g} rad/s, "
            f"damping ratio {m['damping_ratio']:.4g}")


def _verdict(t: Topology, k1, k2, cond, hurwitz, max_re, P, eig_A, gh, gb, tol, slow) -> str:
    parts = []
    if not t.leaders:
        parts.append("The graph has no leader, so G is singular (Assumption 4 fails).")
    elif t.unreached():
        parts.append(f"No leader reaches agent(s) {t.unreached()} (ids "
                     f"{[t.ids[i] for i in t.unreached()]}), so G is singular (Assumption 4 "
                     f"fails).")
    elif cond:
        kind = "has its spectrum in the open right half-plane" if t.directed else \
            "is positive definite"
        parts.append(f"G {kind} (Assumption 4 holds).")
    else:
        parts.append("G does not satisfy Assumption 4.")
    if hurwitz:
        parts.append(f"A_HS is Hurwitz: the slowest error mode decays as exp({max_re:.4g} t).")
        if P is not None:
            ev = np.linalg.eigvalsh(P)
            parts.append(f"The Lyapunov matrix P (A_HS' P + P A_HS = -I) is positive definite "
                         f"(eigenvalues {ev[0]:.4g} to {ev[-1]:.4g}), so V = e' P e is a "
                         f"quadratic Lyapunov function for this topology and gains.")
        parts.append("STABLE.")
    else:
        on_axis = int(np.sum(np.abs(eig_A.real) <= tol))
        if on_axis and max_re <= tol:
            parts.append(f"A_HS is NOT Hurwitz: {on_axis} eigenvalue(s) lie on the imaginary "
                         f"axis (max real part {max_re:.3g}); the errors do not decay "
                         f"(k2 = {k2:g} gives no damping when it is 0): NOT asymptotically "
                         f"stable.")
        else:
            parts.append(f"A_HS is NOT Hurwitz: max real part {max_re:.4g} >= 0: UNSTABLE.")
    if gb is not None:
        rel = ">" if gh else "<="
        need = f"; it needs k2 > {math.sqrt(gb * k1):.4g} at k1 = {k1:g}" if not gh and \
            math.isfinite(gb) else ""
        parts.append(f"Directed gain condition k2^2/k1 > max Im(mu)^2/(Re(mu)|mu|^2): "
                     f"{k2 ** 2 / k1:.4g} {rel} {gb:.4g} "
                     f"({'holds' if gh else 'VIOLATED'}){need}.")
    return " ".join(parts)


def sensing_subtopologies(base: Topology, max_edges: int = SENSING_MAX_EDGES) -> list[Topology]:
    """Every topology a sensing range can make of ``base``: each subset of its
    agent pairs (a pair's edges drop together, distance being symmetric) for which
    Assumption 4 still holds.

    Raises
    ------
    ParameterError
        When ``base`` has more than ``max_edges`` pairs (2^pairs - 1 subsets).
    """
    A = base.adjacency
    pairs = sorted({(min(i, j), max(i, j)) for i, j in base.edge_set()})
    if len(pairs) > max_edges:
        raise ParameterError(f"the sensing-range LMI enumerates every subset of the edges: "
                             f"topology {base.name!r} has {len(pairs)} agent pairs "
                             f"(2^{len(pairs)} - 1 = {2 ** len(pairs) - 1} subsets), beyond the "
                             f"limit of {max_edges} pairs ({2 ** max_edges - 1} subsets).")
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
    eigenvalue of any ``A_i' P + P A_i``, computed by numpy independently of the
    solver), ``status`` and a ``statement``.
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
    with warnings.catch_warnings():
        # "inaccurate" solutions are checked below by eigenvalues, independently of the solver.
        warnings.simplefilter("ignore", UserWarning)
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:  # pragma: no cover - solver availability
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
