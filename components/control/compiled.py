"""The controllers' compiled kernels (``kernels.c``): their library, its size limits and
the two calls that both the controller blocks' twins (:mod:`.kernels`) and the
designs' single-call fast paths (:meth:`LinearMPC.solve
<components.control.mpc.LinearMPC.solve>`, :meth:`TubeMPC.solve
<components.control.tube.TubeMPC.solve>`) bind, so there is one route into C.

This module imports no controller: the designs reach it through their public
``kernel_arrays``. The kernels are registered (with the self-test a fresh build runs)
by the blocks' module, :mod:`components.control.blocks`, which the package imports
first.
"""

from __future__ import annotations

from pathlib import Path

from hycosim.automaton.native import Buffers, Call, Library, Signature, Twin

from ..native import MATH_H

__all__ = ["LIBRARY", "LIMITS", "QPTwin", "fits", "mpc_select", "tube_select"]

#: The MPC box test, the batched dual active set and the tube step (``kernels.c``).
LIBRARY = Library("control", [Path(__file__).resolve().parent / "kernels.c"], [
    Signature("k_mpc_select", """
        int N; const int64_t *mode?; int64_t code; int n; int m; int ne; int nd;
        const double *X; const double *Up; const double *Ex?; const double *WT;
        const double *centre; const double *half; double *plans; double *U; double *Zout;
        int64_t *counts; int64_t *rej; int nv"""),
    Signature("k_mpc_qp", """
        int k; const int64_t *rows; int nz; int nv; int nd; int m; const double *Z;
        const double *WT; const double *M; const double *lo; const double *hi;
        const double *lo0?; const double *hi0?; int8_t *act?; double *plans; int8_t *status;
        int64_t *info; int maxit; double *lamy?"""),
    Signature("k_tube_select", """
        int N; const int64_t *mode?; int64_t code; int n; int m; int ndist; int nd;
        const double *X; const double *Up; const double *D?; double *Zs; double *Vs;
        double *plans; const double *KT; const double *AT; const double *BT;
        const double *ET?; const double *u_min; const double *u_max; const double *du_min;
        const double *du_max; const double *WT; const double *centre; const double *half;
        double *U; int64_t *projected; int64_t *counts; int64_t *rej"""),
], [MATH_H])

#: The MPC and tube kernels' stack buffers: nz = n + m + nd entries of z, 2 Nc m of v,
#: and (tube) n, m <= 64. A larger design keeps its block on numpy.
LIMITS = {"nz": 256, "nv": 512, "n": 64, "m": 64}


def fits(mpc, n: int = 0, m: int = 0, *, tube: bool = False) -> bool:
    """Whether a :class:`~components.control.mpc.LinearMPC` design (with the tube's
    ``n``, ``m``) fits the kernels' buffers. The MPC's box test and batched active set
    hold state and output bounds as further entries of v (``n_bounds`` of them in all);
    the tube's step (``tube``: a tube's nominal design) holds input boxes only, so a
    nominal design with state or output bounds keeps the tube on numpy."""
    bounded = int(getattr(mpc, "p", 0)) > 0  # state or output bounds
    if tube and bounded:
        return False
    return (mpc.nz <= LIMITS["nz"] and mpc.n_bounds <= LIMITS["nv"] and n <= LIMITS["n"]
            and m <= LIMITS["m"])


def mpc_select(lib, b: Buffers, modes, code: int, U, *, n: int, m: int, WT, centre, half,
               nd: int) -> Call:
    """The compiled box test of :meth:`LinearMPC.solve_rows
    <components.control.mpc.LinearMPC.solve_rows>` for the instances whose entry of
    ``modes`` is ``code`` (all for None), on the buffers ``b`` (``X``, ``U_prev``,
    ``extra`` or None, ``plans``, ``counts``, ``Z``, ``rej``), with the affine map ``WT``
    (nz, nv) of z = [x, u_prev, extra] onto v and its box ``centre`` +- ``half``; the
    first ``nd`` entries of v are the plan. The inputs go to their rows of ``U``, the
    refused instances to ``b.rej`` (their z in ``b.Z``); the call returns how many."""
    nz, nv = WT.shape
    return LIBRARY["k_mpc_select"].bind(
        lib, N=len(U), mode=modes, code=code, n=n, m=m, ne=nz - n - m, nd=nd, X=b.X,
        Up=b.U_prev, Ex=b.extra, WT=WT, centre=centre, half=half, plans=b.plans, U=U,
        Zout=b.Z, counts=b.counts, rej=b.rej, nv=nv)


def tube_select(lib, tube, b: Buffers, modes, code: int, U) -> Call:
    """The compiled :meth:`TubeMPC.solve_rows <components.control.tube.TubeMPC.solve_rows>`
    where the nominal MPC's unconstrained move holds, for the instances whose entry of
    ``modes`` is ``code`` (all for None), on the buffers ``b`` (``X``, ``U_prev``, the
    nominal ``Zs``, ``Vs``, ``plans``, ``counts``, ``projected``); the inputs go to their
    rows of ``U``. The instances whose nominal move needs the QP are left untouched and
    listed in ``b.rej`` (the call returns how many). Only for a design without a
    target."""
    nom, t = tube.nominal, tube.kernel_arrays
    k = nom.kernel_arrays
    return LIBRARY["k_tube_select"].bind(
        lib, N=len(U), mode=modes, code=code, n=tube.n, m=tube.m, ndist=nom.nd,
        nd=nom.Nc * nom.m, X=b.X, Up=b.U_prev, D=None, Zs=b.Zs, Vs=b.Vs, plans=b.plans,
        KT=t.KT, AT=t.AT, BT=t.BT, ET=None, u_min=tube.u_min, u_max=tube.u_max,
        du_min=tube.du_min, du_max=tube.du_max, WT=k.WT, centre=k.centre,
        half=k.half, U=U, projected=b.projected, counts=b.counts, rej=b.rej)


class QPTwin(Twin):
    """The batched dual active set (:meth:`LinearMPC._active_set
    <components.control.mpc.LinearMPC._active_set>`, row by row, is its reference) in
    one compiled call for all the rows that need it."""

    def __init__(self, ref, lib) -> None:
        super().__init__(ref, lib, LIBRARY)

    def solve(self, mpc, Z, rows, du0, active, plans, status, info, lamy=None) -> None:
        """Rows ``rows`` of ``Z``: ``plans``, ``status`` (OPTIMAL, or left FALLBACK for
        the caller), ``info``, the warm starts ``active`` and, when given, ``lamy`` (per
        row, the largest multiplier of a state or output bound) written in place."""
        lo0, hi0 = (None, None) if du0 is None else du0
        k = mpc.kernel_arrays
        self.bind("k_mpc_qp", k=len(rows), rows=rows, nz=mpc.nz, nv=k.nv, nd=k.nd,
                  m=mpc.m, Z=Z, WT=k.WT, M=k.M, lo=k.lo, hi=k.hi, lo0=lo0, hi0=hi0,
                  act=active, plans=plans, status=status, info=info, maxit=k.maxit,
                  lamy=lamy)()
