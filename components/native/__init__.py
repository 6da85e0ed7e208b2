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

__all__ = ["Buffers", "Call", "choose", "kernels"]

_ENTRIES = ["k_mpc_select", "k_tube_select", "k_position_output", "k_position_observer",
            "k_attitude_error", "k_consensus_output", "k_consensus_estimator", "k_mixer_output"]


def kernels() -> ctypes.CDLL | None:
    """The block kernels' entry points, or ``None`` without a C compiler."""
    lib = compile_library("kernels", [Path(__file__).resolve().parent / "kernels.c"])
    return lib and typed(lib, _ENTRIES)


def choose(kernel: str) -> ctypes.CDLL | None:
    """The block kernels for a block's ``kernel`` choice ('auto', 'c' or 'numpy')."""
    return _choose(kernel, kernels)
