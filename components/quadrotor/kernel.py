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
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["load", "FleetKernel"]

_SOURCE = Path(__file__).resolve().parents[2] / "fmus" / "quadrotor"
_LOADED: dict[str, object] = {}


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hycosim"


def load() -> "FleetKernel | None":
    """The compiled kernel, building it if needed; ``None`` without a C compiler."""
    if "lib" in _LOADED:
        return _LOADED["lib"]  # type: ignore[return-value]
    kernel = None
    src = _SOURCE / "model.c"
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if src.is_file() and cc:
        digest = hashlib.sha256(src.read_bytes() + (_SOURCE / "model.h").read_bytes())
        lib = _cache_dir() / f"quadfleet-{digest.hexdigest()[:16]}.so"
        try:
            if not lib.is_file():
                lib.parent.mkdir(parents=True, exist_ok=True)
                # Build beside the target and rename: concurrent first uses never see
                # a half-written library.
                fd, tmp = tempfile.mkstemp(suffix=".so", dir=lib.parent)
                os.close(fd)
                subprocess.run([cc, "-O2", "-shared", "-fPIC", f"-I{_SOURCE}", str(src), "-o",
                                tmp, "-lm"], check=True, capture_output=True, timeout=120)
                os.replace(tmp, lib)
            kernel = FleetKernel(ctypes.CDLL(str(lib)))
        except (OSError, subprocess.SubprocessError):
            kernel = None  # no usable compiler or cache: the numpy path serves
    _LOADED["lib"] = kernel
    return kernel


class FleetKernel:
    """``fleet_step`` of the C model: N agents, one RK4 step with sub-steps."""

    def __init__(self, lib: ctypes.CDLL):
        f = lib.fleet_step
        p = ctypes.c_void_p
        f.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_double, p, p, p, p, p, p, p]
        f.restype = ctypes.c_int
        self._f = f

    def step(self, n: int, substeps: int, h: float, params: np.ndarray, x_in: np.ndarray,
             x_out: np.ndarray, f_t: np.ndarray, tau: np.ndarray, noise: np.ndarray,
             dist: np.ndarray) -> int:
        """Advance ``x_in`` (N, 12) into ``x_out``; all arrays C-contiguous float64.
        Returns the number of non-finite state entries."""
        return self._f(n, substeps, h, params.ctypes.data, x_in.ctypes.data,
                       x_out.ctypes.data, f_t.ctypes.data, tau.ctypes.data, noise.ctypes.data,
                       dist.ctypes.data)
