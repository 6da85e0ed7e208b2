"""Compiled per-step kernels: the build that makes them and the buffers they use.

At a few instances numpy's cost per call (about 1 us) dominates a fleet
block's step: a block doing 10-40 array operations on arrays of a few
elements spends its time in calls, not arithmetic. Such a block may carry
the same arithmetic in C, one call per step for all instances, behind the
same block interface; its numpy path stays the reference (tests compare
both to 1e-12) and the fallback.

:func:`compile_library` compiles C sources on first use with the machine's
C compiler (``CC``, else ``cc`` or ``gcc``) into a per-user cache
(``$XDG_CACHE_HOME/hycosim``, named by a hash of the sources, so an edit
rebuilds it) and loads the library once per process; without a compiler it
returns ``None`` and blocks keep numpy. Blocks take ``kernel = 'auto'`` (C
when it builds), ``'c'`` (required) or ``'numpy'`` (:func:`choose`);
``HYCOSIM_KERNEL=numpy`` in the environment makes ``'auto'`` mean numpy.

Calls go through ctypes with buffer addresses taken once (taking an address
costs about as much as the call): a block copies its inputs into
:class:`Buffers` it owns and writes its outputs into two sets used in turn,
so a value a consumer read at one step stays valid through the next.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
from pathlib import Path
from typing import Callable, Mapping, Sequence, TypeVar

import numpy as np

from automaton.exceptions import ParameterError

__all__ = ["compile_library", "typed", "choose", "family_kernel", "Buffers", "KERNELS"]

KERNELS = ("auto", "c", "numpy")
K = TypeVar("K")
_HERE = Path(__file__).resolve().parent
_LOADED: dict[str, ctypes.CDLL | None] = {}


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hycosim"


def compile_library(stem: str, sources: Sequence[Path], headers: Sequence[Path] = (),
                    ) -> ctypes.CDLL | None:
    """Build (once, cached by a hash of the files) and load a shared library from C
    ``sources``; ``None`` without a usable C compiler or cache folder."""
    key = f"{stem}:{','.join(map(str, sources))}"
    if key in _LOADED:
        return _LOADED[key]
    lib = None
    import shutil
    import subprocess
    import tempfile

    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    files = [*sources, *headers]
    if cc and all(f.is_file() for f in files):
        # -O3 vectorises the small dense loops; no -ffast-math, so IEEE arithmetic as numpy's.
        flags = ["-O3", "-shared", "-fPIC"]
        digest = hashlib.sha256(" ".join(flags).encode() +
                                b"".join(f.read_bytes() for f in files)).hexdigest()[:16]
        target = _cache_dir() / f"{stem}-{digest}.so"
        try:
            if not target.is_file():
                target.parent.mkdir(parents=True, exist_ok=True)
                # Build beside the target and rename: concurrent first uses never see a
                # half-written library.
                fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
                os.close(fd)
                includes = sorted({f"-I{h.parent}" for h in headers})
                subprocess.run([cc, *flags, *includes, *map(str, sources), "-o", tmp, "-lm"],
                               check=True, capture_output=True, timeout=120)
                os.replace(tmp, target)
            lib = ctypes.CDLL(str(target))
        except (OSError, subprocess.SubprocessError):
            lib = None  # no usable compiler or cache: the numpy paths serve
    _LOADED[key] = lib
    return lib


def typed(lib: ctypes.CDLL, signatures: Mapping[str, tuple]) -> ctypes.CDLL:
    """Give the functions of ``lib`` their ``(restype, argtypes)``; returns ``lib``."""
    for name, (res, args) in signatures.items():
        f = getattr(lib, name)
        f.restype, f.argtypes = res, args
    return lib


def choose(kernel: str, loader: Callable[[], K | None]) -> K | None:
    """The library for a block's ``kernel`` choice: ``'auto'`` (``loader()``, unless
    ``HYCOSIM_KERNEL=numpy`` is set), ``'c'`` (required) or ``'numpy'`` (None)."""
    if kernel not in KERNELS:
        raise ParameterError(f"`kernel` must be 'auto', 'c' or 'numpy'; got {kernel!r}.")
    if kernel == "numpy" or (kernel == "auto" and os.environ.get("HYCOSIM_KERNEL") == "numpy"):
        return None
    lib = loader()
    if kernel == "c" and lib is None:
        raise ParameterError("`kernel` = 'c' needs a C compiler (set CC or install gcc) to "
                             "build the compiled kernels; use kernel='auto' or 'numpy'.")
    return lib


_P, _I, _D = ctypes.c_void_p, ctypes.c_int, ctypes.c_double


def family_kernel() -> ctypes.CDLL | None:
    """The compiled round of :class:`automaton.family.HybridFamily` (``family.c``)."""
    lib = compile_library("family", [_HERE / "family.c"])
    return lib and typed(lib, {"family_round": (_I, [_I, _I] + [_P] * 11 + [_D])})


class Buffers:
    """Named C-contiguous buffers with their addresses taken once.

    ``Buffers(X=(N, 3), plans=block.plans, status=np.zeros(N, np.int8))``: a
    shape makes a float64 buffer of zeros, an array is used as it is (it must be
    C-contiguous and is never replaced by its owner). ``buf.X`` is the array,
    ``buf.p["X"]`` its address.
    """

    def __init__(self, **specs: tuple | np.ndarray) -> None:
        self.p: dict[str, int] = {}
        if "p" in specs:
            raise ValueError("`p` is the address table; name the buffer otherwise")
        for name, spec in specs.items():
            a = spec if isinstance(spec, np.ndarray) else np.zeros(spec)
            if not a.flags.c_contiguous:
                raise ValueError(f"buffer {name!r} must be C-contiguous")
            setattr(self, name, a)
            self.p[name] = a.ctypes.data

    def __getattr__(self, name: str) -> np.ndarray:  # the buffers, for type checkers
        raise AttributeError(f"no buffer {name!r}")
