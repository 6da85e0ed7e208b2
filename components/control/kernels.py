"""The controller blocks' kernel objects: the numpy references.

A controller block (:mod:`components.control.blocks`) calls one small kernel object,
through one method, :meth:`ControlKernel.server`: per output array, a callable
``server(t)`` that writes the inputs of the instances it serves into their rows of
that array and advances their controller state. The objects here are the numpy
references; :func:`automaton.native.accelerate` swaps in their compiled twins
:class:`MPCTwin` and :class:`TubeTwin` (the calls of :mod:`.compiled`), which have the
same method and own their buffers and argument structs. The state (plans, warm
starts, the tube's nominal system, the counts) stays the block's, read by address; the
twins reach it through the public methods of the numpy kernel they are built from.
"""

from __future__ import annotations

from functools import partial
from typing import TYPE_CHECKING, Callable

import numpy as np
from hycosim.automaton.native import Buffers, Twin

from .compiled import LIBRARY, mpc_select, stack, tube_select
from .mpc import FALLBACK

if TYPE_CHECKING:
    from .blocks import ControllerBlock, MPCController, TubeController

__all__ = ["ControlKernel", "MPCKernel", "TubeKernel", "MPCTwin", "TubeTwin"]

Index = slice | np.ndarray
_ALL = slice(None)


class _Reference:
    """A numpy kernel's server for the instances of one mode (all for None)."""

    def __init__(self, control: Callable, modes, code: int, out: np.ndarray):
        self.control, self.modes, self.code, self.out = control, modes, code, out

    def __call__(self, t: float) -> None:
        if self.modes is None:
            self.out[:] = self.control(t, _ALL)
            return
        idx = np.flatnonzero(self.modes == self.code)
        if idx.size == len(self.modes):  # every instance in this mode
            self.out[:] = self.control(t, _ALL)
        elif idx.size:
            self.out[idx] = self.control(t, idx)


class ControlKernel:
    """The numpy kernel of a controller block: :meth:`control` for a set of instances
    (by default the block's own ``_control``, for a user's controller).

    Parameters
    ----------
    block : ControllerBlock
        The block whose inputs and state the kernel reads and advances.
    """

    def __init__(self, block: "ControllerBlock") -> None:
        self.block = block

    def server(self, modes: np.ndarray | None, code: int, out: np.ndarray) -> Callable:
        """``server(t)``: the inputs of the instances whose entry of ``modes`` is
        ``code`` (all for None) into their rows of ``out`` (N, m); ``server.out`` is
        ``out``."""
        return _Reference(self.control, modes, code, out)

    def control(self, t: float, idx: Index) -> np.ndarray:
        """The inputs (k, m) of instances ``idx`` (a slice or index array) at ``t``;
        advances their controller state."""
        return self.block._control(t, idx)

    # The block's state as a compiled twin reads it (by address, or through these).
    @property
    def counts(self) -> np.ndarray:
        """The block's (N, 3) solve counts per instance and status (written in place)."""
        return self.block._counts

    @property
    def qp(self):
        """The block's batched QP kernel object (compiled), or None (numpy)."""
        return self.block._qp

    def log(self, t: float, rows, cause: str) -> None:
        """Record a fallback, projection or clip of instances ``rows`` at ``t``."""
        self.block._log(t, rows, cause)


class MPCKernel(ControlKernel):
    """:class:`~components.control.blocks.MPCController`'s step in numpy (the reference
    of the compiled ``mpc`` kernel): :meth:`LinearMPC.solve_rows
    <components.control.mpc.LinearMPC.solve_rows>` on the stacked rows."""

    block: "MPCController"

    def control(self, t: float, idx: Index) -> np.ndarray:
        b = self.block
        if b.groups is None:
            return self._solve(b.mpc, t, idx)
        U = np.empty((b.N if isinstance(idx, slice) else len(idx), b.m))
        for mpc, pos, inst in b.parts(idx):  # each tuning group's design on its rows
            U[pos] = self._solve(mpc, t, inst)
        return U

    def _solve(self, mpc, t: float, idx: Index) -> np.ndarray:
        """The step of instances ``idx``, all served by ``mpc``."""
        b = self.block
        if b._extra:
            Z = np.hstack([b.rows("x")[idx], b.u_prev[idx]] + [b.rows(p)[idx] for p in b._extra])
        else:
            Z = np.concatenate((b.rows("x")[idx], b.u_prev[idx]), axis=1)
        nd, nb = mpc.Nc * mpc.m, mpc.n_bounds
        plans, active = b.plans[idx, :nd], b.active[idx, :nb]
        U, status = mpc.solve_rows(Z, plans, active=active)
        b.plans[idx, :nd], b.active[idx, :nb] = plans, active
        b._count(idx, status)
        if status.any() and (status == FALLBACK).any():
            b._log(t, b._rows[idx][status == FALLBACK], "solver failure")
        if mpc.soft and len(mpc.softened):  # the hard bounds could not all hold
            b._log(t, b._rows[idx][mpc.softened], "softened")
        return U

    def extra_into(self, out: np.ndarray) -> None:
        """The instances' extra inputs (r, d) side by side into ``out`` (N, ne)."""
        b = self.block
        np.concatenate([b.rows(p) for p in b._extra], axis=1, out=out)

    def qp_rows(self, Z: np.ndarray, plans: np.ndarray, idx: np.ndarray, active: np.ndarray,
                qp, softened: bool = False):
        """The QPs of rows ``idx`` of ``Z`` (the design's batched QP, through the kernel
        object ``qp`` or numpy); their status codes (and with ``softened`` the instances
        whose soft plan left a state or output bound). With tuning groups each group's
        rows go to its own design, gathered into arrays of that design's widths."""
        b = self.block
        if b.groups is None:
            status = b.mpc._qp_rows(Z, plans, None, idx, active, qp)
            soft = np.array(b.mpc._soft_rows if b.mpc.soft else [], dtype=np.int64)
            return (status, soft) if softened else status
        status = np.empty(len(idx), dtype=np.int8)
        soft_all: list = []
        for g, pos, inst in b.groups.split(idx):
            mpc = b.designs[g]
            nd, nb = mpc.Nc * mpc.m, mpc.n_bounds
            Zg = np.ascontiguousarray(Z[inst])
            Pg = np.ascontiguousarray(plans[inst, :nd])
            Ag = np.ascontiguousarray(active[inst, :nb])
            status[pos] = mpc._qp_rows(Zg, Pg, None, np.arange(len(Zg)), Ag, qp)
            plans[inst, :nd], active[inst, :nb] = Pg, Ag
            if mpc.soft and mpc._soft_rows:
                soft_all.append(np.asarray(inst)[np.array(mpc._soft_rows, dtype=np.int64)])
        soft = np.sort(np.concatenate(soft_all)) if soft_all else np.zeros(0, dtype=np.int64)
        return (status, soft) if softened else status


class TubeKernel(ControlKernel):
    """:class:`~components.control.blocks.TubeController`'s step in numpy (the reference
    of the compiled ``tube`` kernel): :meth:`TubeMPC.solve_rows
    <components.control.tube.TubeMPC.solve_rows>` on the instances' nominal systems."""

    block: "TubeController"

    def control(self, t: float, idx: Index) -> np.ndarray:
        b = self.block
        fresh = ~b.started[idx]
        if fresh.any():
            b.enter(b._rows[idx][fresh], t)
        U, status, out = self.solve(idx, t)
        b._count(idx, status)
        if out.any():
            b.projected[b._rows[idx][out]] += 1
            b._log(t, b._rows[idx][out], "projection")
        return U

    def start_served(self, modes, code: int, t: float) -> None:
        """On the block's first call after it is (re)initialised, start the nominal
        systems of the instances served (whose entry of ``modes`` is ``code``, all for
        None) that have none yet; a switch starts the others as they enter."""
        b = self.block
        if b._first_call:
            served = np.ones(b.N, dtype=bool) if modes is None else modes == code
            fresh = served & ~b.started
            if fresh.any():
                b.enter(np.flatnonzero(fresh), t)
            b._first_call = False

    def solve(self, idx: Index, t: float = 0.0, constrained: bool = False
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The numpy tube step of instances ``idx`` (its QP rows in one compiled call
        when the block has the QP kernel); its fallbacks are logged with their cause.
        With tuning groups each group's tube steps its own rows."""
        b = self.block
        if b.groups is None:
            return self._solve(b.tube, idx, t, constrained)
        k = b.N if isinstance(idx, slice) else len(idx)
        U, status, out = np.empty((k, b.m)), np.empty(k, dtype=np.int8), np.empty(k, bool)
        for tube, pos, inst in b.parts(idx):
            U[pos], status[pos], out[pos] = self._solve(tube, inst, t, constrained)
        return U, status, out

    def _solve(self, tube, idx: Index, t: float, constrained: bool
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        b = self.block
        nd, nb = tube.nominal.Nc * tube.m, tube.nominal.n_bounds
        z, v, plans, active = b.z[idx], b.v[idx], b.plans[idx, :nd], b.active[idx, :nb]
        X, U_prev = b.rows("x")[idx], b.u_prev[idx]
        z0, v0 = z.copy(), v.copy()
        U, status, out = tube.solve_rows(X, U_prev, z, v, plans, *b._target_inputs(idx),
                                         active=active, qp=b._qp, constrained=constrained)
        b.z[idx], b.v[idx], b.plans[idx, :nd], b.active[idx, :nb] = z, v, plans, active
        fb = status == FALLBACK
        if fb.any():
            # the cause, judged on the first move's box (exact without a target; with one,
            # the target's shift is left out of this check) and, with state or output
            # bounds, by the QP solver's own finding of infeasibility
            empty = b._tightened_empty(X[fb], U_prev[fb], z0[fb], v0[fb], tube)
            nom = tube.nominal
            if nom.p and len(nom.infeasible):
                found = np.zeros(len(status), dtype=bool)
                found[nom.infeasible] = True
                empty |= found[fb]
            rows = b._rows[idx][fb]
            b._log(t, rows[empty], "infeasible tightened problem")
            b._log(t, rows[~empty], "solver failure")
        return U, status, out


class _ControlTwin(Twin):
    """A controller kernel in C: :meth:`server` binds the kernel's call on the twin's
    buffers for one output array; the server writes the instances' inputs there."""

    reference: ControlKernel

    def __init__(self, ref: ControlKernel, lib) -> None:
        super().__init__(ref, lib, LIBRARY)

    def _buffers(self, **specs) -> Buffers:
        """``specs``, with the block's ``U_prev`` and counts (by address) and the list
        of the instances the kernel refuses."""
        ref = self.reference
        return Buffers(**specs, U_prev=ref.block.u_prev, counts=ref.counts,
                       rej=np.zeros(ref.block.N, np.int64))

    def server(self, modes, code, out):
        call = self._select(modes, code, out)
        server = partial(self._control_into, call, out, modes, code)  # one C-level call
        server.out = out  # type: ignore[attr-defined]
        return server

    def _select(self, modes, code, out):
        raise NotImplementedError

    def _control_into(self, call, U, modes, code, t) -> None:
        raise NotImplementedError


class MPCTwin(_ControlTwin):
    """:class:`MPCKernel` in C: the box test of every served instance in one call, the
    refused ones' QPs in one batched call."""

    reference: MPCKernel

    def __init__(self, ref: MPCKernel, lib) -> None:
        super().__init__(ref, lib)
        blk, mpc = ref.block, ref.block.mpc
        N, ne = blk.N, mpc.nz - mpc.n - mpc.m
        self._b = self._buffers(X=(N, mpc.n), plans=blk.plans, Z=(N, mpc.nz),
                                extra=(N, ne) if ne else None, act=blk.active)
        # tuning groups: the designs stacked, one call for every group
        self._stack = None if blk.groups is None else stack(blk.designs, blk.groups.index)

    def _select(self, modes, code, out):
        mpc = self.reference.block.mpc
        k = mpc.kernel_arrays
        # the refused instances' QPs in the same call where the block has the QP kernel
        qp = mpc if self.reference.qp is not None and self._b.act is not None else None
        return mpc_select(self._lib, self._b, modes, code, out, n=mpc.n, m=mpc.m, WT=k.WT,
                          centre=k.centre, half=k.half, nd=mpc.Nc * mpc.m, groups=self._stack,
                          qp=qp)

    def _control_into(self, call, U, modes, code, t) -> None:
        b, ref = self._b, self.reference
        blk = ref.block
        b.X[...] = blk.u["x"]  # (N, n), or (n,) broadcast into N = 1
        if b.extra is not None:
            ref.extra_into(b.extra)
        fb = b.counts[:, FALLBACK].copy()
        self._refused(call(), U, fb, t)

    def _refused(self, refused: int, U, fb: np.ndarray, t: float) -> None:
        """The instances the box test refused: their QPs in one call, and the solver's
        failures among them logged (``fb``: the fallback counts before the step)."""
        b, ref = self._b, self.reference
        counts = b.counts
        softened = np.zeros(0, dtype=np.int64)
        if refused:  # the instances that fail the box test: their QPs in one call
            idx = b.rej[:refused]
            status, softened = ref.qp_rows(b.Z, b.plans, idx, b.act, ref.qp, softened=True)
            U[idx] = b.U_prev[idx] + b.plans[idx, :ref.block.m]
            counts[idx, status] += 1
        new = np.flatnonzero(counts[:, FALLBACK] != fb)
        if new.size:  # the MPC's problem is always feasible (du = 0): the solver failed
            ref.log(t, new, "solver failure")
        if softened.size:  # the hard bounds could not all hold (a soft design's plan)
            ref.log(t, softened, "softened")

    def native_ops(self, modes, code: int, U) -> list | None:
        """The ops of a native step (:mod:`automaton.chain`) that serve the instances whose
        entry of ``modes`` is ``code`` into ``U``, the QPs of the refused ones in the
        handler; None for a design with extra inputs (r, d)."""
        from hycosim.automaton.chain import Op

        if self._b.extra is not None:
            return None
        call = self._select(modes, code, U)

        def refused(n: int, t: float) -> None:
            if n < 0:
                call()  # raises KernelError
            self._refused(n, U, self._b.counts[:, FALLBACK].copy(), t)

        return [Op(call, handler=refused)]


class TubeTwin(_ControlTwin):
    """:class:`TubeKernel` in C where the nominal MPC's unconstrained move holds; the
    instances whose move needs the QP go to the reference's :meth:`TubeKernel.solve`
    in one batch."""

    reference: TubeKernel

    def __init__(self, ref: TubeKernel, lib) -> None:
        super().__init__(ref, lib)
        blk = ref.block
        self._b = self._buffers(X=(blk.N, blk.tube.n), Zs=blk.z, Vs=blk.v, plans=blk.plans,
                                projected=blk.projected, act=blk.active)
        # tuning groups: the tubes stacked, one call for every group
        self._stack = None if blk.groups is None else stack(
            [d.nominal for d in blk.designs], blk.groups.index, tubes=blk.designs)

    def _select(self, modes, code, out):
        return tube_select(self._lib, self.reference.block.tube, self._b, modes, code, out,
                           groups=self._stack, qp=self.reference.qp is not None)

    def _control_into(self, call, U, modes, code, t) -> None:
        ref = self.reference
        blk = ref.block
        ref.start_served(modes, code, t)
        b = self._b
        b.X[...] = blk.u["x"]  # (N, n), or (n,) broadcast into N = 1
        before = blk.projected.copy()
        refused = call()
        if refused:  # their nominal move needs the QP: straight to the batched QP
            self._solve_refused(refused, U, t)
        new = np.flatnonzero(blk.projected != before)
        if new.size:
            ref.log(t, new, "projection")

    def _solve_refused(self, refused: int, U, t: float) -> np.ndarray:
        """The refused instances' steps by the batched QP; those it projected."""
        ref, b = self.reference, self._b
        idx = b.rej[:refused].copy()
        U[idx], status, out = ref.solve(idx, t, constrained=True)
        b.counts[idx, status] += 1
        ref.block.projected[idx[out]] += 1
        return idx[out]

    def native_ops(self, modes, code: int, U) -> list:
        """The ops of a native step (:mod:`automaton.chain`) that serve the instances whose
        entry of ``modes`` is ``code`` into ``U``: the compiled step (it lists the inputs it
        projects), the refused instances' QPs in its handler, then the projections logged
        (a watch on their count) as the Python step logs them, in one call per step."""
        from hycosim.automaton.chain import Op, library, watch_op

        N = self.reference.block.N
        prj, nproj = np.zeros(N, dtype=np.int64), np.zeros(1, dtype=np.int64)
        call = tube_select(self._lib, self.reference.block.tube, self._b, modes, code, U,
                           groups=self._stack, prj=prj, nproj=nproj,
                           qp=self.reference.qp is not None)

        def log(t: float, extra=()) -> None:
            new = np.union1d(prj[:nproj[0]], np.asarray(extra, dtype=np.int64))
            nproj[0] = 0
            if new.size:
                self.reference.log(t, new, "projection")

        def refused(n: int, t: float) -> None:
            if n < 0:
                call()  # raises KernelError
            log(t, self._solve_refused(n, U, t))

        def projected(n: int, t: float) -> None:
            log(t)

        return [Op(call, handler=refused, keep=(prj, nproj)),
                watch_op(library(), nproj, projected)]
