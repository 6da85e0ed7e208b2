"""The compiled twins of the fleet blocks' numpy kernel objects.

Each twin has the methods of the numpy kernel object it is built from (and takes
its parameters from it), and owns what the C call needs: its argument structs
(:class:`automaton.native.Call`, fields by name), the C-contiguous buffers they
point to, the output buffers used in turn (a value it returned stays valid through
the next call), and the copies that keep those addresses stable when a block hands
back an array of its own (after ``set_state``, say). None of that reaches the block.
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np
from hycosim.automaton.native import Buffers
from hycosim.components.control.mpc import FALLBACK

from . import SIGNATURES as S
from . import checked

__all__ = ["TWINS", "PositionTwin", "ErrorTwin", "ConsensusTwin", "MixerTwin", "FleetTwin",
           "QPTwin", "MPCTwin", "TubeTwin", "mpc_select", "tube_select"]


class _Twin:
    """The reference's parameters as attributes (read-only here too)."""

    def __init__(self, reference) -> None:
        self.reference = reference

    def __getattr__(self, name: str):
        return getattr(self.reference, name)


class PositionTwin(_Twin):
    """:class:`components.quadrotor.position.PositionKernel` in C."""

    def __init__(self, ref, lib) -> None:
        super().__init__(ref)
        N, p = ref.N, ref.params
        b = self._in = Buffers(accel=(N, 3), state=(N, 12), d_hat=(N, 3), f_t=(N,),
                               v_prev=(N, 3), a_pred=(N, 3),
                               par=np.array([p.m, p.g, *ref.f_range, math.tan(ref.max_tilt),
                                             0.0]), obs=(4,))
        self._out = tuple(Buffers(f_t=(N, 1), att=(N, 3), cmd=(N, 3)) for _ in range(2))
        self._calls = [S["k_position_output"].bind(
            lib, N=N, accel=b.accel, state=b.state, d_hat=b.d_hat, p=b.par, f_t=o.f_t,
            att=o.att, cmd=o.cmd) for o in self._out]
        # In place: the kernel reads each entry of v_prev, a_pred, d_hat before it
        # overwrites it.
        self._observe = S["k_position_observer"].bind(
            lib, N=N, has_prev=0, state=b.state, f_t=b.f_t, v_prev=b.v_prev, a_pred=b.a_pred,
            d_hat=b.d_hat, p=b.obs, v_out=b.v_prev, a_out=b.a_pred, d_out=b.d_hat)
        self._flip = 0

    def output(self, accel, state, d_hat, psi):
        b = self._in
        self._flip ^= 1
        o = self._out[self._flip]
        b.accel[...] = accel  # (N, 3), or (3,) broadcast into N = 1
        b.state[...] = state
        if d_hat is not b.d_hat:  # else the observer's buffer already
            b.d_hat[...] = d_hat
        b.par[5] = psi
        self._calls[self._flip]()
        return o.f_t, o.att, o.cmd

    def observe(self, state, f_t, prev, d_hat, h):
        b = self._in
        b.state[...] = state
        b.f_t[...] = f_t
        if d_hat is not b.d_hat:
            b.d_hat[...] = d_hat
        if prev is not None and prev[0] is not b.v_prev:  # after set_state
            b.v_prev[...] = prev[0]
            b.a_pred[...] = prev[1]
        if b.obs[3] != h:
            p = self.reference.params
            b.obs[:] = (p.m, p.g, 1.0 - math.exp(-self.reference.bandwidth * h), h)
        self._observe.args.has_prev = prev is not None
        self._observe()
        return b.d_hat, (b.v_prev, b.a_pred)


class ErrorTwin(_Twin):
    """:class:`components.quadrotor.attitude.ErrorKernel` in C (its state is the
    reference's: ``prev_ref`` by address, ``started``)."""

    def __init__(self, ref, lib) -> None:
        super().__init__(ref)
        N = ref.N
        b = self._in = Buffers(state=(N, 12), ref=(N, 3))
        self._out = (np.zeros((N, 6)), np.zeros((N, 6)))
        self._calls = [S["k_attitude_error"].bind(
            lib, N=N, started=1, dt=ref.dt, state=b.state, ref=b.ref, prev_ref=ref.prev_ref,
            xi=xi) for xi in self._out]
        self._flip = 0

    @property
    def started(self) -> bool:
        return self.reference.started

    @started.setter
    def started(self, value: bool) -> None:
        self.reference.started = value

    def output(self, state, ref):
        b, k = self._in, self.reference
        self._flip ^= 1
        call = self._calls[self._flip]
        b.state[...] = state
        b.ref[...] = ref
        if k.started:
            call()  # also stores ref into prev_ref
        else:  # no backward difference at the first sample
            call.args.started = 0
            call()
            call.args.started = 1
            k.started = True
        return self._out[self._flip]


class MixerTwin(_Twin):
    """:class:`components.quadrotor.mixer.MixerKernel` in C."""

    def __init__(self, ref, lib) -> None:
        super().__init__(ref)
        N = ref.N
        b = self._in = Buffers(f_t=(N,), tau=(N, 3), lag=(N, 4))
        out = tuple(Buffers(T=(N, 4), w=(N, 4), sat=(N, 1)) for _ in range(2))
        self._calls = [S["k_mixer_output"].bind(
            lib, N=N, f_t=b.f_t, tau=b.tau, UT=ref.UT, MT=ref.MT, t_max=ref.t_max, eta=None,
            lag=b.lag if ref.lagged else None, T=o.T, w=o.w, sat=o.sat) for o in out]
        self._views = [(o.T, o.w[:, :1], o.w[:, 1:], o.sat) for o in out]
        self._eta: object = None  # the efficiency table bound to the calls
        self._flip, self._N = 0, N

    def output(self, f_t, tau, eta, lag):
        b = self._in
        self._flip ^= 1
        b.f_t[...] = f_t.reshape(self._N)
        b.tau[...] = tau  # (N, 3), or (3,) broadcast into N = 1
        if eta is not self._eta:  # the tables change at the fault start times only
            for c in self._calls:
                c.set(eta=eta)
            self._eta = eta
        if lag is not None:
            b.lag[...] = lag
        self._calls[self._flip]()
        return self._views[self._flip]


class ConsensusTwin(_Twin):
    """:class:`components.formation.consensus.ConsensusKernel` in C (always through
    padded neighbour lists)."""

    def __init__(self, ref, lib) -> None:
        super().__init__(ref)
        n = ref.n
        ref.padded = True
        self._lib, self._gamma = lib, ref.gamma
        self._in = Buffers(state=(n, 12), ref=(9,), offsets=np.array(ref.offsets),
                           gains=np.array([ref.k1, ref.k2]), gh=(1,))
        self._out = tuple(Buffers(acc=(n, 3), Z=(n, 6), ff=(n, 3)) for _ in range(2))
        self._ah = (np.zeros((n, 3)), np.zeros((n, 3)))  # a_hat: two buffers in turn
        self._flip = 0

    def use(self, topo) -> None:
        ref, b, lib = self.reference, self._in, self._lib
        ref.use(topo)
        nbr = np.ascontiguousarray(ref.nbr, dtype=np.int64)
        w = np.ascontiguousarray(ref._w3[:, :, 0])
        lead = ref.leaders.astype(np.int8)
        # float64 whatever the topology gives (an edgeless one has int degrees)
        gdiag = np.ascontiguousarray(ref.gdiag[:, 0], dtype=float)
        deg = np.ascontiguousarray(ref.deg[:, 0], dtype=float)
        pin = np.ascontiguousarray(ref.b[:, 0], dtype=float)
        n, dmax = ref.n, nbr.shape[1]
        # [flip][slot of a_hat]; the estimator from slot s into the other one, with
        # r'' of the last output (b.ref[6:9]), as the reference keeps it.
        self._calls = [[S["k_consensus_output"].bind(
            lib, N=n, dmax=dmax, state=b.state, ref=b.ref, offsets=b.offsets, nbr=nbr, w=w,
            gdiag=gdiag, leader=lead, a_hat=a, p=b.gains, acc=o.acc, Z=o.Z, ff=o.ff)
            for a in self._ah] for o in self._out]
        self._estimate = [S["k_consensus_estimator"].bind(
            lib, N=n, dmax=dmax, nbr=nbr, w=w, deg=deg, b=pin, ref_acc=b.ref[6:],
            a_hat=self._ah[s], p=b.gh, a_out=self._ah[1 - s]) for s in (0, 1)]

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

    def estimate(self, a_hat, h):
        s = self._slot(a_hat)
        self._in.gh[0] = self._gamma * h
        self._estimate[s]()
        return self._ah[1 - s]


class FleetTwin(_Twin):
    """:class:`components.quadrotor.plant.FleetRK4` in C (the quadrotor FMU's model):
    the step writes into the other of two state buffers, so the state a block read
    before the step stays as it was."""

    def __init__(self, ref, lib) -> None:
        from hycosim.components.quadrotor.kernel import SIGNATURE

        super().__init__(ref)
        n, p = ref.n, ref.params
        b = self._in = Buffers(f_t=(n,), tau=(n, 3), noise=(n, 3), dist=(n, 3),
                               params=np.array([p.m, p.Ixx, p.Iyy, p.Izz, p.l, p.C, p.t_max,
                                                p.g]))
        self._x = (np.zeros((n, 12)), np.zeros((n, 12)))
        self._calls = [SIGNATURE.bind(lib, n=n, substeps=ref.substeps, h=0.0, params=b.params,
                                      x_in=self._x[s], x_out=self._x[1 - s], f_t=b.f_t,
                                      tau=b.tau, noise=b.noise, dist=b.dist) for s in (0, 1)]

    def step(self, x, f_t, tau, noise, dist, t, h):
        b, xs = self._in, self._x
        if x is xs[0]:
            s = 0
        elif x is xs[1]:
            s = 1
        else:  # the block's own array (after initialize or set_state)
            xs[0][...] = x
            s = 0
        b.f_t[...] = f_t
        b.tau[...] = tau
        b.noise[...] = noise
        b.dist[...] = dist
        call = self._calls[s]
        call.args.h = h
        return xs[1 - s], call() > 0


class QPTwin:
    """The batched dual active set (:meth:`LinearMPC._active_set
    <components.control.mpc.LinearMPC._active_set>`, row by row, is its reference) in
    one compiled call for all the rows that need it."""

    def __init__(self, ref, lib) -> None:
        self._lib = lib

    def solve(self, mpc, Z, rows, du0, active, plans, status, info) -> None:
        """Rows ``rows`` of ``Z``: ``plans``, ``status`` (OPTIMAL, or left FALLBACK for
        the caller), ``info`` and the warm starts ``active`` written in place."""
        lo0, hi0 = (None, None) if du0 is None else du0
        k = mpc.kernel_arrays
        checked(S["k_mpc_qp"].bind(
            self._lib, k=len(rows), rows=rows, nz=mpc.nz, nv=k.nv, nd=k.nv // 2, m=mpc.m,
            Z=Z, WT=k.WT, M=k.M, lo=k.lo, hi=k.hi, lo0=lo0, hi0=hi0, act=active,
            plans=plans, status=status, info=info, maxit=k.maxit)())


def mpc_select(lib, mpc, b, modes, code, U):
    """The compiled box test of :meth:`LinearMPC.solve_rows
    <components.control.mpc.LinearMPC.solve_rows>` for the instances whose entry of
    ``modes`` is ``code`` (all for None), on a controller block's buffers ``b``
    (``X``, ``U_prev``, ``extra`` or None, ``plans``, ``counts``, ``Z``, ``rej``); the
    inputs go to their rows of ``U``, the refused instances to ``b.rej`` (their z in
    ``b.Z``)."""
    n, m, k = mpc.n, mpc.m, mpc.kernel_arrays
    return S["k_mpc_select"].bind(
        lib, N=len(U), mode=modes, code=code, n=n, m=m, ne=mpc.nz - n - m, nd=mpc.Nc * m,
        X=b.X, Up=b.U_prev, Ex=b.extra, WT=k.WT, centre=k.centre, half=k.half,
        plans=b.plans, U=U, Zout=b.Z, counts=b.counts, rej=b.rej, nv=2 * mpc.Nc * m)


def tube_select(lib, tube, b, modes, code, U):
    """The compiled :meth:`TubeMPC.solve_rows <components.control.tube.TubeMPC.solve_rows>`
    where the nominal MPC's unconstrained move holds, for the instances whose entry of
    ``modes`` is ``code`` (all for None), on a controller block's buffers ``b`` (``X``,
    ``U_prev``, the nominal ``Zs``, ``Vs``, ``plans``, ``counts``, ``projected``); the
    inputs go to their rows of ``U``. The instances whose nominal move needs the QP are
    left untouched and listed in ``b.rej``. Only for a design without a target."""
    nom, t = tube.nominal, tube.kernel_arrays
    k = nom.kernel_arrays
    return S["k_tube_select"].bind(
        lib, N=len(U), mode=modes, code=code, n=tube.n, m=tube.m, ndist=nom.nd,
        nd=nom.Nc * nom.m, X=b.X, Up=b.U_prev, D=None, Zs=b.Zs, Vs=b.Vs, plans=b.plans,
        KT=t.KT, AT=t.AT, BT=t.BT, ET=None, u_min=tube.u_min, u_max=tube.u_max,
        du_min=tube.du_min, du_max=tube.du_max, WT=k.WT, centre=k.centre,
        half=k.half, U=U, projected=b.projected, counts=b.counts, rej=b.rej)


class _ControlTwin(_Twin):
    """A controller kernel in C: :meth:`server` binds the kernel's call on the twin's
    buffers for one output array; the server writes the instances' inputs there."""

    def __init__(self, ref, lib) -> None:
        super().__init__(ref)
        self._lib = lib

    def _buffers(self, **specs) -> Buffers:
        """``specs``, with the block's ``U_prev`` and counts (by address) and the list
        of the instances the kernel refuses."""
        blk = self.reference.block
        return Buffers(**specs, U_prev=blk.u_prev, counts=blk._counts,
                       rej=np.zeros(blk.N, np.int64))

    def server(self, modes, code, out):
        call = self._select(modes, code, out)
        server = partial(self._control_into, call, out, modes, code)  # one C-level call
        server.out = out  # type: ignore[attr-defined]
        return server


class MPCTwin(_ControlTwin):
    """:class:`components.control.kernels.MPCKernel` in C: the box test of every served
    instance in one call, the refused ones' QPs in one batched call."""

    def __init__(self, ref, lib) -> None:
        super().__init__(ref, lib)
        blk, mpc = ref.block, ref.block.mpc
        N, ne = blk.N, mpc.nz - mpc.n - mpc.m
        self._b = self._buffers(X=(N, mpc.n), plans=blk.plans, Z=(N, mpc.nz),
                                extra=(N, ne) if ne else None, act=blk.active)

    def _select(self, modes, code, out):
        return mpc_select(self._lib, self.reference.block.mpc, self._b, modes, code, out)

    def _control_into(self, call, U, modes, code, t) -> None:
        b, blk = self._b, self.reference.block
        b.X[...] = blk.u["x"]  # (N, n), or (n,) broadcast into N = 1
        if blk._extra:
            np.concatenate([blk.rows(p) for p in blk._extra], axis=1, out=b.extra)
        counts = b.counts
        fb = counts[:, FALLBACK].copy()
        refused = checked(call())
        if refused:  # the instances that fail the box test: their QPs in one call
            idx = b.rej[:refused]
            status = self.reference.qp_rows(b.Z, b.plans, idx, b.act, blk._qp)
            U[idx] = b.U_prev[idx] + b.plans[idx, :blk.m]
            counts[idx, status] += 1
        new = np.flatnonzero(counts[:, FALLBACK] != fb)
        if new.size:  # the MPC's problem is always feasible (du = 0): the solver failed
            blk._log(t, new, "solver failure")


class TubeTwin(_ControlTwin):
    """:class:`components.control.kernels.TubeKernel` in C where the nominal MPC's
    unconstrained move holds; the instances whose move needs the QP go to the
    reference's :meth:`~components.control.kernels.TubeKernel.solve` in one batch."""

    def __init__(self, ref, lib) -> None:
        super().__init__(ref, lib)
        blk = ref.block
        self._b = self._buffers(X=(blk.N, blk.tube.n), Zs=blk.z, Vs=blk.v, plans=blk.plans,
                                projected=blk.projected)

    def _select(self, modes, code, out):
        return tube_select(self._lib, self.reference.block.tube, self._b, modes, code, out)

    def _control_into(self, call, U, modes, code, t) -> None:
        blk = self.reference.block
        if blk._first_call:
            # Instances that start in this mode (a switch starts the others as they enter).
            served = np.ones(blk.N, dtype=bool) if modes is None else modes == code
            fresh = served & ~blk.started
            if fresh.any():
                blk.enter(np.flatnonzero(fresh), t)
            blk._first_call = False
        b = self._b
        b.X[...] = blk.u["x"]  # (N, n), or (n,) broadcast into N = 1
        before = blk.projected.copy()
        refused = checked(call())
        if refused:  # their nominal move needs the QP: straight to the batched QP
            idx = b.rej[:refused].copy()
            U[idx], status, out = self.reference.solve(idx, t, constrained=True)
            b.counts[idx, status] += 1
            blk.projected[idx[out]] += 1
        new = np.flatnonzero(blk.projected != before)
        if new.size:
            blk._log(t, new, "projection")


#: The twin of each registered kernel that has a kernel object (the family round's and
#: the output check's are in automaton.native).
TWINS = {"qp": QPTwin, "plant": FleetTwin, "consensus": ConsensusTwin, "position": PositionTwin,
         "attitude_error": ErrorTwin, "mixer": MixerTwin, "mpc": MPCTwin, "tube": TubeTwin}
