"""The fleet plant's compiled kernel: the quadrotor FMU's own C model
(``fmus/quadrotor/model.c``, eqs. (12)-(17) and the RK4 sub-steps) built as a
shared library and called through ctypes for all agents at once.

At a few agents numpy's per-call cost dominates the plant's step (about 30
array operations per right-hand side, four per RK4 step); one C call does the
whole step. The library is compiled on first use with the machine's C compiler
into a per-user cache (named by a hash of the sources, so an edit rebuilds it)
and loaded once per process. Without a compiler :func:`load` returns ``None``
and the plant keeps its numpy path, which gives the same numbers to round-off
(a test checks 1e-12).
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from automaton.native import compile_library

__all__ = ["load", "FleetKernel"]

_SOURCE = Path(__file__).resolve().parents[2] / "fmus" / "quadrotor"


def load() -> "FleetKernel | None":
    """The compiled kernel, building it if needed; ``None`` without a C compiler."""
    lib = compile_library("quadfleet", [_SOURCE / "model.c"], [_SOURCE / "model.h"])
    return None if lib is None else FleetKernel(lib)


class FleetKernel:
    """``fleet_step`` of the C model: N agents, one RK4 step with sub-steps.

    :meth:`bind` fixes the parameter and input buffers (their addresses are
    taken once, so a step costs one foreign call); :meth:`step` then advances
    a state buffer into another, given by address.
    """

    def __init__(self, lib: ctypes.CDLL):
        f = lib.fleet_step
        p = ctypes.c_void_p
        f.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_double, p, p, p, p, p, p, p]
        f.restype = ctypes.c_int
        self._f = f
        self._bound: tuple = ()
        self._keep: tuple = ()

    def bind(self, params: np.ndarray, f_t: np.ndarray, tau: np.ndarray, noise: np.ndarray,
             dist: np.ndarray) -> "FleetKernel":
        """Use these C-contiguous float64 buffers (filled in place by the caller)."""
        for a in (params, f_t, tau, noise, dist):
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError("the kernel's buffers must be C-contiguous float64 arrays")
        self._keep = (params, f_t, tau, noise, dist)  # the addresses stay valid
        self._bound = (params.ctypes.data,)
        self._inputs = tuple(a.ctypes.data for a in (f_t, tau, noise, dist))
        return self

    def step(self, n: int, substeps: int, h: float, x_in: int, x_out: int) -> int:
        """Advance the state at address ``x_in`` ((N, 12) float64) into ``x_out``.
        Returns the number of non-finite state entries."""
        return self._f(n, substeps, h, self._bound[0], x_in, x_out, *self._inputs)
