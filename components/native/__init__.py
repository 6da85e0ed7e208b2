"""The components' accelerated kernels: compiled twins of the fleet blocks' numpy
kernels (``kernels.c``), with the objects that own their buffers (:mod:`.twins`).

A fleet block calls one small kernel object (its numpy reference lives beside the
block: ``PositionKernel`` in :mod:`components.quadrotor.position`, ...). Where a
C compiler is there, :func:`accelerate` swaps in the compiled twin of that object
(same methods, same results), which owns its argument structs, its buffers and
their double-buffering; the block does not know which one it has. Each kernel's
arguments are declared once, here, by name and type (:class:`Signature`): the ctypes
struct and the C struct of the generated ``kernel_args.h`` come from the same list.
Every accelerated kernel is in :data:`automaton.native.REGISTRY` (the twin tests and
``studies/benchmarks/kernel_worth.py`` iterate it); ``HYCOSIM_KERNEL_OFF=name,...``
switches single kernels off.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

from hycosim.automaton.native import (
    REGISTRY,
    Buffers,
    Call,
    Signature,
    compile_library,
    header,
    register,
)
from hycosim.automaton.native import choose as _choose

__all__ = ["Buffers", "Call", "LIMITS", "SIGNATURES", "accelerate", "checked", "choose", "fits",
           "kernels", "registered"]

_HERE = Path(__file__).resolve().parent

#: The arguments of every entry point of ``kernels.c``, by name and C type.
SIGNATURES = {s.entry: s for s in (
    Signature("k_mpc_select", """
        int N; const int64_t *mode?; int64_t code; int n; int m; int ne; int nd;
        const double *X; const double *Up; const double *Ex?; const double *WT;
        const double *centre; const double *half; double *plans; double *U; double *Zout;
        int64_t *counts; int64_t *rej; int nv"""),
    Signature("k_mpc_qp", """
        int k; const int64_t *rows; int nz; int nv; int nd; int m; const double *Z;
        const double *WT; const double *M; const double *lo; const double *hi;
        const double *lo0?; const double *hi0?; int8_t *act?; double *plans; int8_t *status;
        int64_t *info; int maxit"""),
    Signature("k_tube_select", """
        int N; const int64_t *mode?; int64_t code; int n; int m; int ndist; int nd;
        const double *X; const double *Up; const double *D?; double *Zs; double *Vs;
        double *plans; const double *KT; const double *AT; const double *BT;
        const double *ET?; const double *u_min; const double *u_max; const double *du_min;
        const double *du_max; const double *WT; const double *centre; const double *half;
        double *U; int64_t *projected; int64_t *counts; int64_t *rej"""),
    Signature("k_position_output", """
        int N; const double *accel; const double *state; const double *d_hat;
        const double *p; double *f_t; double *att; double *cmd"""),
    Signature("k_position_observer", """
        int N; int has_prev; const double *state; const double *f_t; const double *v_prev;
        const double *a_pred; const double *d_hat; const double *p; double *v_out;
        double *a_out; double *d_out"""),
    Signature("k_attitude_error", """
        int N; int started; double dt; const double *state; const double *ref;
        double *prev_ref; double *xi"""),
    Signature("k_consensus_output", """
        int N; int dmax; const double *state; const double *ref; const double *offsets;
        const int64_t *nbr; const double *w; const double *gdiag; const int8_t *leader;
        const double *a_hat; const double *p; double *acc; double *Z; double *ff"""),
    Signature("k_consensus_estimator", """
        int N; int dmax; const int64_t *nbr; const double *w; const double *deg;
        const double *b; const double *ref_acc; const double *a_hat; const double *p;
        double *a_out"""),
    Signature("k_mixer_output", """
        int N; const double *f_t; const double *tau; const double *UT; const double *MT;
        double t_max; const double *eta?; const double *lag?; double *T; double *w;
        double *sat"""),
)}

for _name, _entries, _ref in (
        ("mpc", ["k_mpc_select"], "hycosim.components.control.kernels.MPCKernel"),
        ("qp", ["k_mpc_qp"], "hycosim.components.control.mpc.LinearMPC._active_set"),
        ("tube", ["k_tube_select"], "hycosim.components.control.kernels.TubeKernel"),
        ("position", ["k_position_output", "k_position_observer"],
         "hycosim.components.quadrotor.position.PositionKernel"),
        ("attitude_error", ["k_attitude_error"],
         "hycosim.components.quadrotor.attitude.ErrorKernel"),
        ("consensus", ["k_consensus_output", "k_consensus_estimator"],
         "hycosim.components.formation.consensus.ConsensusKernel"),
        ("mixer", ["k_mixer_output"], "hycosim.components.quadrotor.mixer.MixerKernel"),
        ("plant", ["k_fleet_step"], "hycosim.components.quadrotor.plant.fleet_dynamics")):
    register(_name, "quadfleet" if _name == "plant" else "kernels", _entries, _ref)


def kernels() -> ctypes.CDLL | None:
    """The block kernels' library, or ``None`` without a C compiler."""
    from .selftest import kernels_selftest

    return compile_library("kernels", [_HERE / "kernels.c"],
                           generated={"kernel_args.h": header(list(SIGNATURES.values()),
                                                              "HYCOSIM_KERNEL_ARGS_H")},
                           selftest=kernels_selftest)


def registered() -> dict:
    """:data:`automaton.native.REGISTRY` with every accelerated kernel of the project
    (importing the modules that register theirs)."""
    import hycosim.automaton.family  # noqa: F401 - the family round registers itself there

    return dict(REGISTRY)


def accelerate(name: str, kernel: str, reference, loader=None):
    """The kernel object a block calls: the compiled twin (:mod:`.twins`) of its numpy
    kernel object ``reference`` when ``kernel`` ('auto', 'c', 'numpy') and
    ``HYCOSIM_KERNEL``/``HYCOSIM_KERNEL_OFF`` allow it and a compiler is there, else
    ``reference`` itself. ``loader`` gives the library (default :func:`kernels`)."""
    lib = _choose(kernel, loader or kernels, name)
    if lib is None:
        return reference
    from . import twins

    return twins.TWINS[name](reference, lib)


#: The MPC and tube kernels' stack buffers: nz = n + m + nd entries of z, 2 Nc m of v,
#: and (tube) n, m <= 64. A larger design keeps its block on numpy.
LIMITS = {"nz": 256, "nv": 512, "n": 64, "m": 64}


def fits(mpc, n: int = 0, m: int = 0) -> bool:
    """Whether a :class:`~components.control.mpc.LinearMPC` design (with the tube's
    ``n``, ``m``) fits the kernels' buffers; a design with state or output bounds never
    does (the kernels hold input boxes only)."""
    return (not getattr(mpc, "p", 0) and mpc.nz <= LIMITS["nz"] and
            2 * mpc.Nc * mpc.m <= LIMITS["nv"] and
            n <= LIMITS["n"] and m <= LIMITS["m"])


def checked(result: int) -> int:
    """A kernel's count, which is never negative unless the sizes were not checked."""
    if result < 0:
        raise RuntimeError("a controller kernel refused its sizes (see components.native."
                           "LIMITS); the block should have chosen numpy")
    return result


def choose(kernel: str, name: str | None = None) -> ctypes.CDLL | None:
    """The block kernels for a block's ``kernel`` choice ('auto', 'c' or 'numpy') and
    the accelerated kernel ``name`` (see :func:`automaton.native.switched_off`)."""
    return _choose(kernel, kernels, name)
