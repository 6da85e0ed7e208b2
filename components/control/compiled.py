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
from typing import NamedTuple

import numpy as np
from hycosim.automaton.native import Buffers, Call, Library, Signature, Twin

from ..native import MATH_H

__all__ = ["LIBRARY", "LIMITS", "QPTwin", "Stack", "fits", "mpc_select", "stack",
           "tube_select"]

#: The MPC box test, the batched dual active set and the tube step (``kernels.c``).
LIBRARY = Library("control", [Path(__file__).resolve().parent / "kernels.c"], [
    Signature("k_mpc_select", """
        int N; const int64_t *mode?; int64_t code; int n; int m; int ne; int nd;
        const double *X; const double *Up; const double *Ex?; const double *WT;
        const double *centre; const double *half; double *plans; double *U; double *Zout;
        int64_t *counts; int64_t *rej; int nv; const int64_t *group?; const int64_t *woff?;
        const int64_t *voff?; const int64_t *nvg?; const int64_t *ndg?; int ps;
        const double *M?; const double *qlo?; const double *qhi?; int maxit; int8_t *act?;
        int as; int soft; double penalty; const int64_t *moff?; const int64_t *maxitg?"""),
    Signature("k_mpc_qp", """
        int k; const int64_t *rows; int nz; int nv; int nd; int m; const double *Z;
        const double *WT; const double *M; const double *lo; const double *hi;
        const double *lo0?; const double *hi0?; int8_t *act?; double *plans; int8_t *status;
        int64_t *info; int maxit; double *lamy?; int ny0"""),
    Signature("k_tube_select", """
        int N; const int64_t *mode?; int64_t code; int n; int m; int ndist; int nd;
        const double *X; const double *Up; const double *D?; double *Zs; double *Vs;
        double *plans; const double *KT; const double *AT; const double *BT;
        const double *ET?; const double *u_min; const double *u_max; const double *du_min;
        const double *du_max; const double *WT; const double *centre; const double *half;
        double *U; int64_t *projected; int64_t *counts; int64_t *rej; const int64_t *group?;
        const int64_t *woff?; const int64_t *voff?; const int64_t *nvg?; const int64_t *ndg?;
        int ps; int64_t *prj?; int64_t *nproj?; const double *M?; const double *qlo?;
        const double *qhi?; int maxit; int8_t *act?; int as; const int64_t *moff?;
        const int64_t *maxitg?"""),
], [MATH_H])

#: The MPC and tube kernels' stack buffers: nz = n + m + nd entries of z, 2 Nc m of v,
#: and (tube) n, m <= 64. A larger design keeps its block on numpy.
LIMITS = {"nz": 256, "nv": 512, "n": 64, "m": 64}


def fits(mpc, n: int = 0, m: int = 0, *, outputs: bool = False) -> bool:
    """Whether a :class:`~components.control.mpc.LinearMPC` design (with the tube's
    ``n``, ``m``) fits the kernels' buffers. A design with state or output bounds fits
    only with ``outputs`` (the MPC's box test and the batched QP treat their rows as the
    input's; the tube's step holds input boxes only)."""
    p = getattr(mpc, "p", 0)
    if p and not outputs:
        return False
    return (mpc.nz <= LIMITS["nz"] and mpc.n_bounds <= LIMITS["nv"] and
            2 * mpc.Nc * mpc.m <= LIMITS["nv"] and n <= LIMITS["n"] and m <= LIMITS["m"])


class Stack(NamedTuple):
    """The designs of a fleet's tuning groups as one kernel call reads them
    (:func:`stack`): instance ``i`` uses design ``group[i]``, whose ``W'`` starts at entry
    ``woff[g]`` of ``WT`` and its box at entry ``voff[g]`` of ``centre`` and ``half``,
    with ``nvg[g]`` rows of v and a plan of ``ndg[g]`` entries; plans are ``ps`` apart.
    ``tube`` holds the tubes' gains, models and bounds, one group after another."""

    group: np.ndarray
    WT: np.ndarray
    centre: np.ndarray
    half: np.ndarray
    woff: np.ndarray
    voff: np.ndarray
    nvg: np.ndarray
    ndg: np.ndarray
    ps: int
    tube: dict | None = None
    #: the batched QP's data, stacked: M (group g's from entry moff[g]), the bounds of v
    #: (from voff[g], as the box), each group's iteration limit
    M: np.ndarray | None = None
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None
    moff: np.ndarray | None = None
    maxitg: np.ndarray | None = None


def stack(designs, group: np.ndarray, tubes=None) -> Stack:
    """The :class:`Stack` of ``designs`` (:class:`~components.control.mpc.LinearMPC`,
    one per group; the tubes' nominal MPCs with ``tubes``) for the instances' ``group``
    (int64, one per instance)."""
    ks = [d.kernel_arrays for d in designs]
    nds = [d.Nc * d.m for d in designs]
    sizes = [k.WT.size for k in ks]
    widths = [k.WT.shape[1] for k in ks]
    i64 = np.int64
    tube = None
    if tubes is not None:
        arrays = [t.kernel_arrays for t in tubes]
        tube = {name: np.ascontiguousarray(np.concatenate([np.ravel(v) for v in vals]))
                for name, vals in (("KT", [a.KT for a in arrays]), ("AT", [a.AT for a in arrays]),
                                   ("BT", [a.BT for a in arrays]),
                                   ("u_min", [t.u_min for t in tubes]),
                                   ("u_max", [t.u_max for t in tubes]),
                                   ("du_min", [t.du_min for t in tubes]),
                                   ("du_max", [t.du_max for t in tubes]))}
    return Stack(np.ascontiguousarray(group, dtype=i64),
                 np.concatenate([k.WT.ravel() for k in ks]),
                 np.concatenate([k.centre for k in ks]), np.concatenate([k.half for k in ks]),
                 np.array(np.cumsum([0, *sizes])[:-1], dtype=i64),
                 np.array(np.cumsum([0, *widths])[:-1], dtype=i64),
                 np.array(widths, dtype=i64), np.array(nds, dtype=i64), max(nds), tube,
                 np.concatenate([k.M.ravel() for k in ks]), np.concatenate([k.lo for k in ks]),
                 np.concatenate([k.hi for k in ks]),
                 np.array(np.cumsum([0, *[k.M.size for k in ks]])[:-1], dtype=i64),
                 np.array([k.maxit for k in ks], dtype=i64))


def _groups(st: Stack | None) -> dict:
    """The tuning-group fields of a kernel call (all None for one design)."""
    if st is None:
        return dict(group=None, woff=None, voff=None, nvg=None, ndg=None)
    return dict(group=st.group, woff=st.woff, voff=st.voff, nvg=st.nvg, ndg=st.ndg)


def _qp_fields(mpc, st: Stack | None, active) -> dict:
    """The batched QP's fields of a select kernel (its QPs in the same call, ``active``
    the warm starts), or the fields that leave them to the caller (``active`` None)."""
    if active is None:
        return dict(M=None, qlo=None, qhi=None, maxit=0, act=None, **{"as": 0}, moff=None,
                    maxitg=None)
    if st is not None:
        return dict(M=st.M, qlo=st.lo, qhi=st.hi, maxit=0, act=active,
                    **{"as": active.shape[1]}, moff=st.moff, maxitg=st.maxitg)
    k = mpc.kernel_arrays
    return dict(M=k.M, qlo=k.lo, qhi=k.hi, maxit=k.maxit, act=active,
                **{"as": active.shape[1]}, moff=None, maxitg=None)


def mpc_select(lib, b: Buffers, modes, code: int, U, *, n: int, m: int, WT, centre, half,
               nd: int, groups: Stack | None = None, qp=None) -> Call:
    """The compiled box test of :meth:`LinearMPC.solve_rows
    <components.control.mpc.LinearMPC.solve_rows>` for the instances whose entry of
    ``modes`` is ``code`` (all for None), on the buffers ``b`` (``X``, ``U_prev``,
    ``extra`` or None, ``plans``, ``counts``, ``Z``, ``rej``), with the affine map ``WT``
    (nz, nv) of z = [x, u_prev, extra] onto v and its box ``centre`` +- ``half``; the
    first ``nd`` entries of v are the plan. The inputs go to their rows of ``U``, the
    refused instances to ``b.rej`` (their z in ``b.Z``); the call returns how many.
    With ``groups`` (a :class:`Stack`) each instance uses its group's design instead.
    With ``qp`` (the design, a :class:`~components.control.mpc.LinearMPC`) the refused
    instances' QPs are solved in the same call (warm starts ``b.act``) and only those it
    cannot settle (or a soft design's multiplier test refuses) are left to the caller."""
    nz, nv = WT.shape
    ps = nd
    if groups is not None:
        WT, centre, half, ps = groups.WT, groups.centre, groups.half, groups.ps
        nv = int(groups.nvg.max())
    soft = qp is not None and bool(qp.soft)
    return LIBRARY["k_mpc_select"].bind(
        lib, N=len(U), mode=modes, code=code, n=n, m=m, ne=nz - n - m, nd=nd, X=b.X,
        Up=b.U_prev, Ex=b.extra, WT=WT, centre=centre, half=half, plans=b.plans, U=U,
        Zout=b.Z, counts=b.counts, rej=b.rej, nv=nv, ps=ps, soft=int(soft),
        penalty=float(qp.penalty) if soft else 0.0, **_groups(groups),
        **_qp_fields(qp, groups, None if qp is None else b.act))


def tube_select(lib, tube, b: Buffers, modes, code: int, U,
                groups: Stack | None = None, prj=None, nproj=None, qp: bool = False) -> Call:
    """The compiled :meth:`TubeMPC.solve_rows <components.control.tube.TubeMPC.solve_rows>`
    where the nominal MPC's unconstrained move holds, for the instances whose entry of
    ``modes`` is ``code`` (all for None), on the buffers ``b`` (``X``, ``U_prev``, the
    nominal ``Zs``, ``Vs``, ``plans``, ``counts``, ``projected``); the inputs go to their
    rows of ``U``. The instances whose nominal move needs the QP are left untouched and
    listed in ``b.rej`` (the call returns how many). Only for a design without a
    target. With ``groups`` (a :class:`Stack` of the tubes) each instance uses its
    group's tube; ``tube`` is then the first group's (for the sizes). With ``prj`` and
    ``nproj`` (int64 (N,), (1,)) the call lists the instances it projected. With ``qp`` the
    nominal QPs of the refused instances are solved in the same call (warm starts
    ``b.act``); only those it cannot settle are left to the caller."""
    nom, t = tube.nominal, tube.kernel_arrays
    k = nom.kernel_arrays
    arrays = dict(KT=t.KT, AT=t.AT, BT=t.BT, u_min=tube.u_min, u_max=tube.u_max,
                  du_min=tube.du_min, du_max=tube.du_max, WT=k.WT, centre=k.centre,
                  half=k.half)
    nd = ps = nom.Nc * nom.m
    if groups is not None:
        arrays.update(groups.tube or {}, WT=groups.WT, centre=groups.centre,
                      half=groups.half)
        nd, ps = int(groups.ndg.max()), groups.ps
    return LIBRARY["k_tube_select"].bind(
        lib, N=len(U), mode=modes, code=code, n=tube.n, m=tube.m, ndist=nom.nd,
        nd=nd, X=b.X, Up=b.U_prev, D=None, Zs=b.Zs, Vs=b.Vs, plans=b.plans, ET=None,
        U=U, projected=b.projected, counts=b.counts, rej=b.rej, ps=ps, prj=prj, nproj=nproj,
        **arrays, **_groups(groups), **_qp_fields(nom, groups, b.act if qp else None))


class QPTwin(Twin):
    """The batched dual active set (:meth:`LinearMPC._active_set
    <components.control.mpc.LinearMPC._active_set>`, row by row, is its reference) in
    one compiled call for all the rows that need it."""

    def __init__(self, ref, lib) -> None:
        super().__init__(ref, lib, LIBRARY)
        # a bound call per design, its per-call arrays set anew (binding costs ten sets)
        self._calls: dict[int, tuple] = {}

    def solve(self, mpc, Z, rows, du0, active, plans, status, info, lamy=None) -> None:
        """Rows ``rows`` of ``Z``: ``plans``, ``status`` (OPTIMAL, or left FALLBACK for
        the caller), ``info`` and the warm starts ``active`` written in place; with
        ``lamy`` (N,) each solved row's largest state/output-bound multiplier."""
        lo0, hi0 = (None, None) if du0 is None else du0
        per = dict(k=len(rows), rows=rows, Z=Z, lo0=lo0, hi0=hi0, act=active, plans=plans,
                   status=status, info=info, lamy=lamy)
        hit = self._calls.get(id(mpc))
        if hit is None or hit[0] is not mpc:
            k = mpc.kernel_arrays
            nd = mpc.Nc * mpc.m
            call = self.bind("k_mpc_qp", nz=mpc.nz, nv=k.nv, nd=nd, m=mpc.m, WT=k.WT, M=k.M,
                             lo=k.lo, hi=k.hi, maxit=k.maxit, ny0=2 * nd, **per)
            self._calls[id(mpc)] = (mpc, call)
        else:
            call = hit[1]
            call.set(**per)
        call()
