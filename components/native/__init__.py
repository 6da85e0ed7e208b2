"""The compiled twins of the fleet blocks' numpy paths (``kernels.c``).

The position layer, attitude error, consensus law, mixer and the MPC and
tube-MPC fast paths each carry their per-step arithmetic twice: in numpy (the
reference) and in C, one call per step for all instances. The build, the
``kernel`` choice, the argument tables and the buffers are
:mod:`automaton.native`'s.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

from automaton.native import Buffers, Call, compile_library, typed
from automaton.native import choose as _choose

__all__ = ["Buffers", "Call", "LIMITS", "checked", "choose", "fits", "kernels"]

_ENTRIES = ["k_mpc_select", "k_tube_select", "k_position_output", "k_position_observer",
            "k_attitude_error", "k_consensus_output", "k_consensus_estimator", "k_mixer_output"]


def kernels() -> ctypes.CDLL | None:
    """The block kernels' entry points, or ``None`` without a C compiler."""
    from .selftest import kernels_selftest

    lib = compile_library("kernels", [Path(__file__).resolve().parent / "kernels.c"],
                          selftest=kernels_selftest)
    return lib and typed(lib, _ENTRIES)


#: The MPC and tube kernels' stack buffers: nz = n + m + nd entries of z, 2 Nc m of v,
#: and (tube) n, m <= 64. A larger design keeps its block on numpy.
LIMITS = {"nz": 256, "nv": 512, "n": 64, "m": 64}


def fits(mpc, n: int = 0, m: int = 0) -> bool:
    """Whether a :class:`~components.control.mpc.LinearMPC` design (with the tube's
    ``n``, ``m``) fits the kernels' buffers."""
    return (mpc.nz <= LIMITS["nz"] and 2 * mpc.Nc * mpc.m <= LIMITS["nv"] and
            n <= LIMITS["n"] and m <= LIMITS["m"])


def checked(result: int) -> int:
    """A kernel's count, which is never negative unless the sizes were not checked."""
    if result < 0:
        raise RuntimeError("a controller kernel refused its sizes (see components.native."
                           "LIMITS); the block should have chosen numpy")
    return result


def choose(kernel: str) -> ctypes.CDLL | None:
    """The block kernels for a block's ``kernel`` choice ('auto', 'c' or 'numpy')."""
    return _choose(kernel, kernels)
