"""The compiled twins of the fleet blocks' numpy paths (``kernels.c``).

The position layer, attitude error, consensus law, mixer and the MPC and
tube-MPC fast paths each carry their per-step arithmetic twice: in numpy (the
reference) and in C, one call per step for all instances. The build, the
``kernel`` choice and the buffers are :mod:`automaton.native`'s.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

from automaton.native import Buffers, compile_library, typed
from automaton.native import choose as _choose

__all__ = ["Buffers", "choose", "kernels"]

_P, _I, _L, _D = ctypes.c_void_p, ctypes.c_int, ctypes.c_int64, ctypes.c_double
_SIGNATURES = {
    "mpc_select": (_I, [_I, _P, _L, _I, _I, _I, _I] + [_P] * 11),
    "tube_select": (_I, [_I, _P, _L, _I, _I, _I, _I] + [_P] * 21),
    "position_output": (None, [_I] + [_P] * 7),
    "position_observer": (None, [_I, _I] + [_P] * 9),
    "attitude_error": (None, [_I, _I, _D] + [_P] * 4),
    "consensus_output": (None, [_I, _I] + [_P] * 12),
    "consensus_estimator": (None, [_I, _I] + [_P] * 8),
    "mixer_output": (None, [_I] + [_P] * 4 + [_D] + [_P] * 5),
}


def kernels() -> ctypes.CDLL | None:
    """The block kernels with their signatures, or ``None`` without a C compiler."""
    lib = compile_library("kernels", [Path(__file__).resolve().parent / "kernels.c"])
    return lib and typed(lib, _SIGNATURES)


def choose(kernel: str) -> ctypes.CDLL | None:
    """The block kernels for a block's ``kernel`` choice ('auto', 'c' or 'numpy')."""
    return _choose(kernel, kernels)
