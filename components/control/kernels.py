"""The controller blocks' kernel objects: the numpy references.

A controller block (:mod:`components.control.blocks`) calls one small kernel object,
through one method, :meth:`ControlKernel.server`: per output array, a callable
``server(t)`` that writes the inputs of the instances it serves into their rows of
that array and advances their controller state. The objects here are the numpy
references; :func:`components.native.accelerate` swaps in the compiled twin of
:class:`MPCKernel` or :class:`TubeKernel` (:mod:`components.native.twins`), which has
the same method and owns its buffers and argument structs. The state (plans, warm
starts, the tube's nominal system, the counts) stays the block's, read by address.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

import numpy as np

from .mpc import FALLBACK

if TYPE_CHECKING:
    from .blocks import ControllerBlock, MPCController, TubeController

__all__ = ["ControlKernel", "MPCKernel", "TubeKernel"]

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


class MPCKernel(ControlKernel):
    """:class:`~components.control.blocks.MPCController`'s step in numpy (the reference
    of the compiled ``mpc`` kernel): :meth:`LinearMPC.solve_rows
    <components.control.mpc.LinearMPC.solve_rows>` on the stacked rows."""

    block: "MPCController"

    def control(self, t: float, idx: Index) -> np.ndarray:
        b = self.block
        if b._extra:
            Z = np.hstack([b.rows("x")[idx], b.u_prev[idx]] + [b.rows(p)[idx] for p in b._extra])
        else:
            Z = np.concatenate((b.rows("x")[idx], b.u_prev[idx]), axis=1)
        plans, active = b.plans[idx], b.active[idx]
        U, status = b.mpc.solve_rows(Z, plans, active=active)
        b.plans[idx], b.active[idx] = plans, active
        b._count(idx, status)
        if status.any() and (status == FALLBACK).any():
            b._log(t, b._rows[idx][status == FALLBACK], "solver failure")
        if b.mpc.soft and len(b.mpc.softened):  # the hard bounds could not all hold
            b._log(t, b._rows[idx][b.mpc.softened], "softened")
        return U

    def qp_rows(self, Z: np.ndarray, plans: np.ndarray, idx: np.ndarray, active: np.ndarray,
                qp) -> np.ndarray:
        """The QPs of rows ``idx`` of ``Z`` (the design's batched QP, through the kernel
        object ``qp`` or numpy); their status codes."""
        return self.block.mpc._qp_rows(Z, plans, None, idx, active, qp)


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

    def solve(self, idx: Index, t: float = 0.0, constrained: bool = False
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The numpy tube step of instances ``idx`` (its QP rows in one compiled call
        when the block has the QP kernel); its fallbacks are logged with their cause."""
        b = self.block
        z, v, plans, active = b.z[idx], b.v[idx], b.plans[idx], b.active[idx]
        X, U_prev = b.rows("x")[idx], b.u_prev[idx]
        z0, v0 = z.copy(), v.copy()
        U, status, out = b.tube.solve_rows(X, U_prev, z, v, plans, *b._target_inputs(idx),
                                           active=active, qp=b._qp, constrained=constrained)
        b.z[idx], b.v[idx], b.plans[idx], b.active[idx] = z, v, plans, active
        fb = status == FALLBACK
        if fb.any():
            # the cause, judged on the first move's box (exact without a target; with one,
            # the target's shift is left out of this check)
            empty = b._tightened_empty(X[fb], U_prev[fb], z0[fb], v0[fb])
            rows = b._rows[idx][fb]
            b._log(t, rows[empty], "infeasible tightened problem")
            b._log(t, rows[~empty], "solver failure")
        return U, status, out
