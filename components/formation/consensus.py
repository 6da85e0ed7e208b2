"""Formation (D2, D8): offsets, the error measurements of eqs. (25)-(27), (30),
and the consensus law of eq. (52) as a block.

With ``e_i = p_i - delta_i - r`` (agent i's distance from its slot), the
consensus law is

    a_i = -k1 [sum_j a_ij (e_i - e_j) + b_i e_i] - k2 [same for velocities] + a_ff,i

i.e. ``a = -(k1 G e + k2 G e') + a_ff`` with G of eq. (21). Leaders use the
reference acceleration as feed-forward; followers do not see it, so each runs
a distributed estimate ``a_hat_i' = gamma [sum_j a_ij (a_hat_j - a_hat_i) +
b_i (r'' - a_hat_i)]`` from its neighbours (D2: without it an accelerating
leader leaves the followers a steady lag).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hycosim.automaton.block import Block
from hycosim.automaton.native import (
    Buffers,
    Frozen,
    Library,
    Signature,
    Twin,
    accelerate,
    agree,
    register,
)
from hycosim.automaton.validate import as_array, nonnegative_float, positive_float

from .graph import Topology, TopologyLog, sensing_topology

__all__ = ["formation_error", "ConsensusKernel", "ConsensusTwin", "ConsensusLaw", "LIBRARY"]


def formation_error(topology: Topology, positions: np.ndarray, velocities: np.ndarray,
                    offsets: np.ndarray, ref_pos: np.ndarray, ref_vel: np.ndarray) -> np.ndarray:
    """The weighted formation error of each agent, eq. (27)/(30), shape (N, 6):
    ``sum_j a_ij Z_ij + b_i Z_io`` with ``Z_ij = [(p_i - d_i) - (p_j - d_j);
    v_i - v_j]`` (eq. 25) and ``Z_io = [p_i - d_i - r; v_i - r']`` (eq. 26)."""
    e = np.asarray(positions) - np.asarray(offsets) - np.asarray(ref_pos)
    de = np.asarray(velocities) - np.asarray(ref_vel)
    G = topology.G
    return np.hstack([G @ e, G @ de])


class ConsensusKernel:
    """The consensus law and the leader-acceleration estimate of N agents in numpy: the
    reference of its compiled twin (:class:`ConsensusTwin`).
    :meth:`use` makes a topology the one in force (dense G, or padded neighbour lists
    when ``sparse`` or ``padded``: :attr:`nbr` (n, dmax) and :attr:`weights`, row i's
    neighbours and their weights, padded with (i, 0))."""

    def __init__(self, n: int, k1: float, k2: float, offsets: np.ndarray, gamma: float,
                 sparse: bool | None):
        self.n, self.k1, self.k2, self.offsets, self.gamma = n, k1, k2, offsets, gamma
        self._sparse_opt = sparse
        self.padded = False  # whether use() always makes the neighbour lists (the twin's)
        self._ref_acc = np.zeros(3)

    def use(self, topo: Topology) -> None:
        """Make ``topo`` the one in force (its G, adjacency, degrees, leaders)."""
        n = topo.n
        ptr, cols, weights = topo.csr()  # sparse: no N x N matrix unless the dense path runs
        deg = np.diff(ptr)
        dmax = int(deg.max()) if n else 0
        self.sparse = dmax < n / 8 if self._sparse_opt is None else bool(self._sparse_opt)
        if self.sparse or self.padded:
            # Row i's neighbours and weights, padded with (i, 0): A @ v = sum_k W[i,k] v[nbr[i,k]]
            rows = np.repeat(np.arange(n), deg)
            pos = np.arange(rows.size) - ptr[rows]
            self.nbr = np.tile(np.arange(n)[:, None], (1, max(dmax, 1)))
            w = np.zeros((n, max(dmax, 1)))
            self.nbr[rows, pos], w[rows, pos] = cols, weights
            self.weights = w
            self._w3 = w[:, :, None]
        # dense G and adjacency, or None when sparse (then only the neighbour lists serve)
        self._G: np.ndarray | None
        self._A: np.ndarray | None
        self._G, self._A = (None, None) if self.sparse else (topo.G, topo.adjacency)
        self.deg = topo.adjacency.sum(axis=1)[:, None] if not self.sparse else \
            topo.degree()[:, None]
        self.gdiag = self.deg + topo.pinning[:, None]
        self.b = topo.pinning[:, None]
        self.leaders = topo.pinning > 0

    def _Amul(self, v: np.ndarray) -> np.ndarray:
        return (self._w3 * v[self.nbr]).sum(axis=1) if self.sparse else self._A @ v

    def _Gmul(self, v: np.ndarray) -> np.ndarray:
        """G v with G = G^D - G^A + G^L (eq. 21)."""
        return self.gdiag * v - self._Amul(v) if self.sparse else self._G @ v

    def output(self, X: np.ndarray, r: np.ndarray, a_hat: np.ndarray):
        """The desired accelerations (N, 3), formation errors (N, 6) and feed-forward
        (N, 3) for the states ``X`` (N, 12), the reference ``r`` (9) and the estimate
        ``a_hat`` (N, 3)."""
        e = X[:, 0:3] - self.offsets - r[0:3]
        de = X[:, 3:6] - r[3:6]
        Ge, Gde = self._Gmul(e), self._Gmul(de)
        ff = a_hat.copy()
        ff[self.leaders] = r[6:9]
        acc = -self.k1 * Ge - self.k2 * Gde + ff
        self._ref_acc = r[6:9].copy()
        return acc, np.hstack((Ge, Gde)), ff

    def estimate(self, a_hat: np.ndarray, h: float) -> np.ndarray:
        """The estimate after a step ``h`` towards r'' of the last :meth:`output`."""
        da = self._Amul(a_hat) - self.deg * a_hat + self.b * (self._ref_acc - a_hat)
        # Exact enough and stable for gamma * h * lambda_max(G) < 2 (checked by the tests).
        return a_hat + self.gamma * h * da


class ConsensusLaw(Block):
    """The formation law of eq. (52) for all agents.

    Inputs ``state{i}`` (12) for each agent, ``reference`` (9: r, r', r'').
    Outputs ``accel{i}`` (3, desired acceleration), ``formation_error{i}``
    (6, eq. 27) and ``accel_estimate{i}`` (3). With ``array_ports`` (the
    fleet diagram) one port holds every agent: ``state`` (N, 12) -> ``accel``
    (N, 3), ``formation_error`` (N, 6), ``accel_estimate`` (N, 3).

    Parameters
    ----------
    topology : Topology
    k1, k2 : float
    offsets : array (N, 3)
        Formation slots delta_i relative to the reference.
    estimator_gain : float
        gamma of the followers' leader-acceleration estimate (0 turns it off:
        followers get no feed-forward).
    sensing_range : float, optional
        When set, the topology at each step keeps only the edges whose agents
        are within range (Definition 1); the set of topologies seen is in
        :attr:`log`. Costs O(N^2) per step (all pair distances).
    period : float, optional
    array_ports : bool
    sparse : bool, optional
        Multiply by G through padded neighbour lists (O(edges) per step instead of
        O(N^2)); default when the largest degree is below N / 8.
    kernel : {'auto', 'c', 'numpy'}
        The compiled law (:class:`ConsensusTwin`, always through neighbour
        lists) or numpy.
    """

    k1, k2, offsets, gamma = Frozen(), Frozen(), Frozen(), Frozen()

    def __init__(self, name: str, topology: Topology, k1: float, k2: float, offsets=None, *,
                 estimator_gain: float = 20.0, sensing_range: float | None = None,
                 period: float | None = None, array_ports: bool = False,
                 sparse: bool | None = None, kernel: str = "auto"):
        n = topology.n
        self.array_ports = bool(array_ports)
        if self.array_ports:
            ins: dict = {"state": (n, 12), "reference": 9}
            outs: dict = {"accel": (n, 3), "formation_error": (n, 6), "accel_estimate": (n, 3)}
        else:
            ins = {f"state{i}": 12 for i in range(n)}
            ins["reference"] = 9
            outs = {}
            for i in range(n):
                outs.update({f"accel{i}": 3, f"formation_error{i}": 6, f"accel_estimate{i}": 3})
        super().__init__(name, ins, outs, feedthrough=True, period=period)
        topology.check()
        self.topology = topology
        self.k1, self.k2 = positive_float("k1", k1), nonnegative_float("k2", k2)
        self.offsets = np.zeros((n, 3)) if offsets is None else as_array("offsets", offsets,
                                                                         (n, 3))
        self.gamma = nonnegative_float("estimator_gain", estimator_gain)
        self.sensing_range = None if sensing_range is None else \
            positive_float("sensing_range", sensing_range)
        self._k = accelerate("consensus", kernel, ConsensusKernel(
            n, self.k1, self.k2, self.offsets, self.gamma, sparse))
        self.log = TopologyLog()
        self._k.use(topology)
        self._keys = [(f"state{i}", f"accel{i}", f"formation_error{i}", f"accel_estimate{i}")
                      for i in range(n)]
        self._X = np.zeros((n, 12))
        self.a_hat = np.zeros((n, 3))

    @property
    def sparse(self) -> bool:
        """Whether G multiplies through padded neighbour lists (the topology in force)."""
        return self._k.sparse

    def initialize(self, t0: float) -> None:
        self.a_hat = np.zeros((self.topology.n, 3))
        self.log = TopologyLog()
        self._k.use(self.topology)

    def output(self, t: float) -> None:
        u = self.u
        if self.array_ports:
            X = u["state"]
        else:
            X = self._X
            for i, k in enumerate(self._keys):
                X[i] = u[k[0]]
        r = u["reference"]
        if self.sensing_range is not None:
            topo = sensing_topology(self.topology, X[:, :3], self.sensing_range)
            self.log.record(t, topo)
            self._k.use(topo)
        elif not self.log.sequence:
            self.log.record(t, self.topology)
        acc, Z, ff = self._k.output(X, r, self.a_hat)
        y = self.y
        if self.array_ports:
            y["accel"], y["formation_error"], y["accel_estimate"] = acc, Z, ff
        else:
            for i, k in enumerate(self._keys):
                y[k[1]], y[k[2]], y[k[3]] = acc[i], Z[i], ff[i]

    def do_step(self, t: float, h: float) -> None:
        if self.gamma != 0.0:
            self.a_hat = self._k.estimate(self.a_hat, h)

    def get_state(self):
        return self.a_hat.copy()

    def set_state(self, state) -> None:
        self.a_hat = np.array(state, dtype=float)

    def native_plan(self, h: float):
        """The law's part in a native step (:mod:`automaton.chain`): its compiled output
        and estimator (the fleet layout, a fixed graph, compiled kernel only)."""
        if not self.array_ports or self.sensing_range is not None or \
                not isinstance(self._k, ConsensusTwin):
            return None
        return self._k.plan(self, h)


#: The compiled consensus law (``consensus.c``).
LIBRARY = Library("consensus", [Path(__file__).resolve().parent / "consensus.c"], [
    Signature("k_consensus_output", """
        int N; int dmax; const double *state; const double *ref; const double *offsets;
        const int64_t *nbr; const double *w; const double *gdiag; const int8_t *leader;
        const double *a_hat; const double *p; double *acc; double *Z; double *ff"""),
    Signature("k_consensus_estimator", """
        int N; int dmax; const int64_t *nbr; const double *w; const double *deg;
        const double *b; const double *ref_acc; const double *a_hat; const double *p;
        double *a_out"""),
])


class ConsensusTwin(Twin):
    """:class:`ConsensusKernel` in C (always through padded neighbour lists)."""

    def __init__(self, ref: ConsensusKernel, lib) -> None:
        super().__init__(ref, lib, LIBRARY)
        n = ref.n
        ref.padded = True
        self._gamma = ref.gamma
        self._in = Buffers(state=(n, 12), ref=(9,), offsets=np.array(ref.offsets),
                           gains=np.array([ref.k1, ref.k2]), gh=(1,))
        self._out = tuple(Buffers(acc=(n, 3), Z=(n, 6), ff=(n, 3)) for _ in range(2))
        self._ah = (np.zeros((n, 3)), np.zeros((n, 3)))  # a_hat: two buffers in turn
        self._flip = 0

    def use(self, topo) -> None:
        ref, b = self.reference, self._in
        ref.use(topo)
        nbr = np.ascontiguousarray(ref.nbr, dtype=np.int64)
        w = np.ascontiguousarray(ref.weights)
        lead = ref.leaders.astype(np.int8)
        # float64 whatever the topology gives (an edgeless one has int degrees)
        gdiag = np.ascontiguousarray(ref.gdiag[:, 0], dtype=float)
        deg = np.ascontiguousarray(ref.deg[:, 0], dtype=float)
        pin = np.ascontiguousarray(ref.b[:, 0], dtype=float)
        n, dmax = ref.n, nbr.shape[1]
        # [flip][slot of a_hat]; the estimator from slot s into the other one, with
        # r'' of the last output (b.ref[6:9]), as the reference keeps it.
        self._calls = [[self.bind(
            "k_consensus_output", N=n, dmax=dmax, state=b.state, ref=b.ref, offsets=b.offsets,
            nbr=nbr, w=w, gdiag=gdiag, leader=lead, a_hat=a, p=b.gains, acc=o.acc, Z=o.Z,
            ff=o.ff) for a in self._ah] for o in self._out]
        self._estimate = [self.bind(
            "k_consensus_estimator", N=n, dmax=dmax, nbr=nbr, w=w, deg=deg, b=pin,
            ref_acc=b.ref[6:], a_hat=self._ah[s], p=b.gh, a_out=self._ah[1 - s])
            for s in (0, 1)]

    @property
    def sparse(self) -> bool:
        return self.reference.sparse

    def _slot(self, a_hat: np.ndarray) -> int:
        """Which of the two buffers holds ``a_hat`` (copied into one if it is not)."""
        ah = self._ah
        if a_hat is ah[0]:
            return 0
        if a_hat is ah[1]:
            return 1
        ah[0][...] = a_hat  # the block's own array (after initialize or set_state)
        return 0

    def output(self, X, r, a_hat):
        b = self._in
        self._flip ^= 1
        o = self._out[self._flip]
        b.state[...] = X
        b.ref[...] = r
        self._calls[self._flip][self._slot(a_hat)]()
        return o.acc, o.Z, o.ff

    def plan(self, blk: ConsensusLaw, h: float):
        """The native step of ``blk`` (:class:`automaton.chain.Plan`): at phase p the
        estimate is in slot s0 ^ p (s0 without an estimator) and the outputs in buffer
        f0 ^ 1 ^ p, as the Python steps would use them."""
        from hycosim.automaton.chain import Op, Plan

        b = self._in
        s0, f0 = self._slot(blk.a_hat), self._flip
        moving = self._gamma != 0.0
        b.gh[0] = self._gamma * h

        def slot(p: int) -> int:
            return s0 ^ p if moving else s0

        def flip(p: int) -> int:
            return f0 ^ 1 ^ p

        def sync(phase: int) -> None:
            self._flip = flip(phase)
            o = self._out[flip(phase)]
            blk.a_hat = self._ah[slot(phase)]
            blk.y["accel"], blk.y["formation_error"], blk.y["accel_estimate"] = o.acc, o.Z, o.ff

        outs = tuple({"accel": self._out[flip(p)].acc, "formation_error": self._out[flip(p)].Z,
                      "accel_estimate": self._out[flip(p)].ff} for p in (0, 1))
        ops = tuple([Op(self._calls[flip(p)][slot(p)])] for p in (0, 1))
        steps = tuple([Op(self._estimate[slot(p)])] if moving else [] for p in (0, 1))
        return Plan({"state": [b.state], "reference": [b.ref]}, outs, ops, steps, sync=sync)

    def estimate(self, a_hat, h):
        s = self._slot(a_hat)
        self._in.gh[0] = self._gamma * h
        self._estimate[s]()
        return self._ah[1 - s]


def _selftest() -> None:
    """A fresh build against numpy: a ring of four with one leader, the estimator."""
    from .graph import build_topology

    rng = np.random.default_rng(1)
    n = 4

    def state():
        return rng.normal(0, 0.5, (n, 12))

    topo = build_topology("ring", n, [0], 1.0)
    offs = rng.normal(0, 1, (n, 3))
    agree(lambda k: ConsensusLaw("law", topo, 1.5, 2.5, offs, estimator_gain=20.0,
                                 array_ports=True, kernel=k),
          lambda k: {"state": state(), "reference": rng.normal(0, 1, 9)}, 10,
          after=lambda b: b.a_hat)


register("consensus", LIBRARY, ["k_consensus_output", "k_consensus_estimator"],
         "hycosim.components.formation.consensus.ConsensusKernel", twin=ConsensusTwin,
         selftest=_selftest)
