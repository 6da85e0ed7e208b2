"""The fleet plant's compiled kernel: the quadrotor's C model, which the quadrotor FMU
is built from too (``components/quadrotor/native/model.c``, eqs. (12)-(17) and the
RK4 sub-steps), built as a shared library and called through ctypes for all agents at once.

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

import numpy as np

from automaton.native import Call, compile_library, typed

from .native import SOURCE_DIR as _SOURCE

__all__ = ["load", "FleetKernel"]


def load() -> "FleetKernel | None":
    """The compiled kernel, building it if needed; ``None`` without a C compiler."""
    from components.native.selftest import fleet_selftest

    lib = compile_library("quadfleet", [_SOURCE / "model.c"], [_SOURCE / "model.h"],
                          selftest=fleet_selftest)
    return None if lib is None else FleetKernel(lib)


class FleetKernel:
    """``fleet_step`` of the C model: N agents, one RK4 step with sub-steps.

    :meth:`bind` fixes the parameter, input and the two state buffers (their
    addresses packed once into the calls' argument tables); :meth:`step` then
    advances one state buffer into the other in one foreign call.
    """

    def __init__(self, lib: ctypes.CDLL):
        self._fn = typed(lib, ["k_fleet_step"]).k_fleet_step
        self._calls: list[Call] = []

    def bind(self, n: int, substeps: int, params: np.ndarray, f_t: np.ndarray,
             tau: np.ndarray, noise: np.ndarray, dist: np.ndarray,
             states: tuple[np.ndarray, np.ndarray]) -> "FleetKernel":
        """Use these C-contiguous float64 buffers (filled in place by the caller);
        ``states`` are the two (N, 12) state buffers used in turn."""
        for a in (params, f_t, tau, noise, dist, *states):
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError("the kernel's buffers must be C-contiguous float64 arrays")
        self._h = np.zeros(1)
        self._calls = [Call(self._fn, n, substeps, self._h, params, states[s], states[1 - s],
                            f_t, tau, noise, dist) for s in (0, 1)]
        return self

    def step(self, source: int, h: float) -> int:
        """Advance state buffer ``source`` (0 or 1) by ``h`` into the other one.
        Returns the number of non-finite state entries."""
        self._h[0] = h
        return self._calls[source]()
