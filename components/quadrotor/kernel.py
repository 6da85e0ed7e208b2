"""The fleet plant's compiled kernel: the quadrotor's C model, which the quadrotor FMU
is built from too (``components/quadrotor/native/model.c``, eqs. (12)-(17) and the
RK4 sub-steps), built with its entry point ``components/native/fleet.c`` as a shared
library and called through ctypes for all agents at once.

At a few agents numpy's per-call cost dominates the plant's step (about 30
array operations per right-hand side, four per RK4 step); one C call does the
whole step. Without a compiler :func:`load` returns ``None`` and the plant keeps
its numpy kernel (:class:`components.quadrotor.plant.FleetRK4`), which gives the
same numbers to round-off (tests/test_kernels.py).
"""

from __future__ import annotations

import ctypes
from pathlib import Path

from hycosim.automaton.native import Signature, compile_library, header

from .native import SOURCE_DIR as _SOURCE

__all__ = ["load", "SIGNATURE"]

#: The arguments of ``k_fleet_step`` (``components/native/fleet.c``).
SIGNATURE = Signature("k_fleet_step", """
    int n; int substeps; double h; const double *params; const double *x_in;
    double *x_out; const double *f_t; const double *tau; const double *noise;
    const double *dist""")

_ENTRY = Path(__file__).resolve().parents[1] / "native" / "fleet.c"


def load() -> ctypes.CDLL | None:
    """The compiled kernel's library, building it if needed; ``None`` without a C
    compiler."""
    from hycosim.components.native.selftest import fleet_selftest

    return compile_library("quadfleet", [_SOURCE / "model.c", _ENTRY], [_SOURCE / "model.h"],
                           generated={"fleet_args.h": header([SIGNATURE], "HYCOSIM_FLEET_ARGS_H")},
                           selftest=fleet_selftest)
