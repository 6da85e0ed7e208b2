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

import numpy as np

from automaton.block import Block
from automaton.validate import as_array, nonnegative_float, positive_float

from ..native import Buffers, Call, choose
from .graph import Topology, TopologyLog, sensing_topology

__all__ = ["formation_error", "ConsensusLaw"]


def formation_error(topology: Topology, positions: np.ndarray, velocities: np.ndarray,
                    offsets: np.ndarray, ref_pos: np.ndarray, ref_vel: np.ndarray) -> np.ndarray:
    """The weighted formation error of each agent, eq. (27)/(30), shape (N, 6):
    ``sum_j a_ij Z_ij + b_i Z_io`` with ``Z_ij = [(p_i - d_i) - (p_j - d_j);
    v_i - v_j]`` (eq. 25) and ``Z_io = [p_i - d_i - r; v_i - r']`` (eq. 26)."""
    e = np.asarray(positions) - np.asarray(offsets) - np.asarray(ref_pos)
    de = np.asarray(velocities) - np.asarray(ref_vel)
    G = topology.G
    return np.hstack([G @ e, G @ de])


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
        The compiled law (:mod:`components.native`, always through neighbour
        lists) or numpy.
    """

    def __init__(self, name: str, topology: Topology, k1: float, k2: float, offsets=None, *,
                 estimator_gain: float = 20.0, sensing_range: float | None = None,
                 period: float | None = None, array_ports: bool = False,
                 sparse: bool | None = None, kernel: str = "auto"):
        self._lib = choose(kernel)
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
        self._sparse_opt = sparse
        self.log = TopologyLog()
        if self._lib is not None:
            self._in = Buffers(state=(n, 12), ref=(9,), offsets=np.array(self.offsets),
                               gains=np.array([self.k1, self.k2]), gh=(1,))
            self._out = tuple(Buffers(acc=(n, 3), Z=(n, 6), ff=(n, 3)) for _ in range(2))
            self._ah = (np.zeros((n, 3)), np.zeros((n, 3)))  # a_hat: two buffers in turn
            self._flip = 0
        self._use(topology)
        self._keys = [(f"state{i}", f"accel{i}", f"formation_error{i}", f"accel_estimate{i}")
                      for i in range(n)]
        self._X = np.zeros((n, 12))
        self.a_hat = np.zeros((n, 3))
        self._ref_acc = np.zeros(3)

    def _use(self, topo: Topology) -> None:
        """Make ``topo`` the one in force (its G, adjacency, degrees, leaders)."""
        self._topo = topo
        n = topo.n
        ptr, cols, weights = topo.csr()  # sparse: no N x N matrix unless the dense path runs
        deg = np.diff(ptr)
        dmax = int(deg.max()) if n else 0
        self.sparse = dmax < n / 8 if self._sparse_opt is None else bool(self._sparse_opt)
        if self.sparse or self._lib is not None:
            # Row i's neighbours and weights, padded with (i, 0): A @ v = sum_k W[i,k] v[nbr[i,k]]
            rows = np.repeat(np.arange(n), deg)
            pos = np.arange(rows.size) - ptr[rows]
            self._nbr = np.tile(np.arange(n)[:, None], (1, max(dmax, 1)))
            w = np.zeros((n, max(dmax, 1)))
            self._nbr[rows, pos], w[rows, pos] = cols, weights
            self._w3 = w[:, :, None]
        self._G: np.ndarray | None = None if self.sparse else topo.G
        self._A: np.ndarray | None = None if self.sparse else topo.adjacency
        self._deg = topo.adjacency.sum(axis=1)[:, None] if not self.sparse else \
            topo.degree()[:, None]
        self._gdiag = self._deg + topo.pinning[:, None]
        self._b = topo.pinning[:, None]
        self._leaders = topo.pinning > 0
        if self._lib is not None:
            nbr = np.ascontiguousarray(self._nbr, dtype=np.int64)
            w = np.ascontiguousarray(self._w3[:, :, 0])
            lead = self._leaders.astype(np.int8)
            gdiag = np.ascontiguousarray(self._gdiag[:, 0])
            deg = np.ascontiguousarray(self._deg[:, 0])
            pin = np.ascontiguousarray(self._b[:, 0], dtype=float)
            b, lib, dmax = self._in, self._lib, nbr.shape[1]
            # [flip][slot of a_hat]; the estimator from slot s into the other one, with
            # r'' of the last output (b.ref[6:9]) as _ref_acc is on the numpy path.
            self._calls = [[Call(lib.k_consensus_output, n, dmax, b.state, b.ref, b.offsets, nbr,
                                 w, gdiag, lead, a, b.gains, o.acc, o.Z, o.ff) for a in self._ah]
                           for o in self._out]
            self._estimate = [Call(lib.k_consensus_estimator, n, dmax, nbr, w, deg, pin,
                                   b.ref[6:], self._ah[s], b.gh, self._ah[1 - s])
                              for s in (0, 1)]

    def _Amul(self, v: np.ndarray) -> np.ndarray:
        return (self._w3 * v[self._nbr]).sum(axis=1) if self.sparse else self._A @ v

    def _Gmul(self, v: np.ndarray) -> np.ndarray:
        """G v with G = G^D - G^A + G^L (eq. 21)."""
        return self._gdiag * v - self._Amul(v) if self.sparse else self._G @ v

    def initialize(self, t0: float) -> None:
        self.a_hat = np.zeros((self.topology.n, 3))
        self.log = TopologyLog()
        self._use(self.topology)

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
            self._use(topo)
        elif not self.log.sequence:
            self.log.record(t, self.topology)
        if self._lib is not None:
            return self._output_c(X, r)
        e = X[:, 0:3] - self.offsets - r[0:3]
        de = X[:, 3:6] - r[3:6]
        Ge, Gde = self._Gmul(e), self._Gmul(de)
        ff = self.a_hat.copy()
        ff[self._leaders] = r[6:9]
        acc = -self.k1 * Ge - self.k2 * Gde + ff
        Z = np.hstack((Ge, Gde))
        y = self.y
        if self.array_ports:
            y["accel"], y["formation_error"], y["accel_estimate"] = acc, Z, ff
        else:
            for i, k in enumerate(self._keys):
                y[k[1]] = acc[i]
                y[k[2]] = Z[i]
                y[k[3]] = ff[i]
        self._ref_acc = r[6:9].copy()

    def _slot(self) -> int:
        """Which of the kernel's two buffers holds a_hat (moved into one if needed)."""
        ah = self._ah
        if self.a_hat is not ah[0] and self.a_hat is not ah[1]:  # after initialize/set_state
            ah[0][...] = self.a_hat
            self.a_hat = ah[0]
        return 0 if self.a_hat is ah[0] else 1

    def _output_c(self, X: np.ndarray, r: np.ndarray) -> None:
        b = self._in
        self._flip ^= 1
        o = self._out[self._flip]
        b.state[...] = X
        b.ref[...] = r
        self._calls[self._flip][self._slot()]()
        y = self.y
        if self.array_ports:
            y["accel"], y["formation_error"], y["accel_estimate"] = o.acc, o.Z, o.ff
        else:
            for i, k in enumerate(self._keys):
                y[k[1]], y[k[2]], y[k[3]] = o.acc[i], o.Z[i], o.ff[i]

    def do_step(self, t: float, h: float) -> None:
        if self.gamma == 0.0:
            return
        if self._lib is not None:
            s = self._slot()
            self._in.gh[0] = self.gamma * h
            self._estimate[s]()
            self.a_hat = self._ah[1 - s]
            return
        a = self.a_hat
        da = self._Amul(a) - self._deg * a + self._b * (self._ref_acc - a)
        # Exact enough and stable for gamma * h * lambda_max(G) < 2 (checked by the tests).
        self.a_hat = a + self.gamma * h * da

    def get_state(self):
        return self.a_hat.copy()

    def set_state(self, state) -> None:
        self.a_hat = np.array(state, dtype=float)
