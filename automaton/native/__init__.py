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

Calls go through ctypes with one argument, a table of the buffer addresses
packed once (:class:`Call`; taking an address costs about as much as a call,
and a call with eighteen arguments three times one with one): a block copies
its inputs into :class:`Buffers` it owns and writes its outputs into two sets
used in turn, so a value a consumer read at one step stays valid through the
next. A block packs its parameters when it is built: changing one of its
attributes afterwards reaches the numpy path only (build a new block instead).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
from pathlib import Path
from typing import Callable, Sequence, TypeVar

import numpy as np

from automaton.exceptions import ParameterError

__all__ = ["compile_library", "typed", "choose", "check_kernel", "family_kernel", "Buffers", "Call",
           "KERNELS", "kernel_status"]

KERNELS = ("auto", "c", "numpy")
K = TypeVar("K")
_HERE = Path(__file__).resolve().parent
_LOADED: dict[str, ctypes.CDLL | None] = {}


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hycosim"


def compile_library(stem: str, sources: Sequence[Path], headers: Sequence[Path] = (), *,
                    python: bool = False) -> ctypes.CDLL | None:
    """Build (once, cached by a hash of the files and flags) and load a shared library
    from C ``sources``; ``None`` without a usable C compiler or cache folder. With
    ``python`` the sources use the Python C API: they are built against this
    interpreter's headers and loaded with :class:`ctypes.PyDLL` (calls keep the GIL)."""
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
        # -O3 vectorises the small dense loops; no -ffast-math and no fused multiply-adds,
        # so each operation rounds as numpy's does.
        flags = ["-O3", "-ffp-contract=off", "-shared", "-fPIC"]
        if python:
            import sys
            import sysconfig

            # the interpreter is part of the key: another Python gets its own build
            flags += [f"-I{sysconfig.get_paths()['include']}", f"-DHYCOSIM_PY={sys.hexversion}"]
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
                try:
                    subprocess.run([cc, *flags, *includes, *map(str, sources), "-o", tmp,
                                    "-lm"], check=True, capture_output=True, timeout=120)
                    os.replace(tmp, target)
                finally:
                    if os.path.exists(tmp):  # a failed build leaves nothing behind
                        os.unlink(tmp)
            lib = (ctypes.PyDLL if python else ctypes.CDLL)(str(target))
        except (OSError, subprocess.SubprocessError):
            lib = None  # no usable compiler or cache: the numpy paths serve
    _LOADED[key] = lib
    return lib


def typed(lib: ctypes.CDLL, names: Sequence[str]) -> ctypes.CDLL:
    """Declare the table entry points ``names`` of ``lib``: ``int name(const int64_t *)``
    (see :class:`Call`); returns ``lib``."""
    for name in names:
        f = getattr(lib, name)
        f.restype, f.argtypes = ctypes.c_int, [ctypes.c_void_p]
    return lib


class Call:
    """One kernel call with its argument table packed once.

    ``Call(lib.k_name, N, X, out, None)``: each argument becomes an int64 word, an
    int (or bool) as it is, an array by its address (the array is kept alive here;
    it must be C-contiguous, and a double scalar is passed as a 1-element array),
    ``None`` as 0. ``call()`` runs the kernel and returns its int; a word that
    changes between steps is set in ``call.a``.
    """

    def __init__(self, fn: Callable[[int], int], *args: int | bool | np.ndarray | None):
        self.keep = [x for x in args if isinstance(x, np.ndarray)]
        for k, x in enumerate(args):
            if isinstance(x, np.ndarray) and not x.flags.c_contiguous:
                raise ValueError(f"argument {k} of the kernel call must be a C-contiguous "
                                 f"array; got strides {x.strides} for shape {x.shape}")
        self.a = np.array([x.ctypes.data if isinstance(x, np.ndarray) else int(x or 0)
                           for x in args], dtype=np.int64)
        self._fn, self._p = fn, self.a.ctypes.data

    def __call__(self) -> int:
        return self._fn(self._p)


def choose(kernel: str, loader: Callable[[], K | None]) -> K | None:
    """The library for a block's ``kernel`` choice: ``'auto'`` (``loader()``, unless
    ``HYCOSIM_KERNEL=numpy`` is set), ``'c'`` (required) or ``'numpy'`` (None)."""
    if kernel not in KERNELS:
        raise ParameterError(f"`kernel` must be 'auto', 'c' or 'numpy'; got {kernel!r}.")
    if kernel == "numpy" or (kernel == "auto" and os.environ.get("HYCOSIM_KERNEL") == "numpy"):
        return None
    lib = loader()
    if kernel == "c" and lib is None:
        raise ParameterError("`kernel` = 'c' needs the compiled kernels, which could not be "
                             "built here (no C compiler found: set CC or install gcc; or the "
                             "build failed); use kernel='auto' or 'numpy'.")
    return lib


def check_kernel() -> ctypes.CDLL | None:
    """The compiled output check of :class:`automaton.master.Master` (``check.c``)."""
    lib = compile_library("check", [_HERE / "check.c"], python=True)
    if lib is not None:
        f = lib.check_outputs
        f.restype, f.argtypes = ctypes.c_ssize_t, [ctypes.py_object, ctypes.c_void_p]
    return lib


def family_kernel() -> ctypes.CDLL | None:
    """The compiled round of :class:`automaton.family.HybridFamily` (``family.c``)."""
    lib = compile_library("family", [_HERE / "family.c"])
    return lib and typed(lib, ["k_family_round"])


class Buffers:
    """Named C-contiguous buffers a block owns for its kernel calls.

    ``Buffers(X=(N, 3), plans=block.plans, status=np.zeros(N, np.int8))``: a
    shape makes a float64 buffer of zeros, an array is used as it is (it must be
    C-contiguous and is never replaced by its owner, only written in place),
    ``None`` stands for an absent optional buffer.
    """

    def __init__(self, **specs: tuple | np.ndarray | None) -> None:
        for name, spec in specs.items():
            if spec is None:  # an optional buffer the kernel is given as NULL
                setattr(self, name, None)
                continue
            a = spec if isinstance(spec, np.ndarray) else np.zeros(spec)
            if not a.flags.c_contiguous:
                raise ValueError(f"buffer {name!r} must be C-contiguous")
            setattr(self, name, a)

    def __getattr__(self, name: str) -> np.ndarray:  # the buffers, for type checkers
        raise AttributeError(f"no buffer {name!r}")


def kernel_status() -> tuple[str | None, str]:
    """Whether this process's blocks ran compiled kernels: ``("c", "")``, ``("numpy",
    why)`` or ``(None, "")`` when no block asked for one. Read it after a run (it looks at
    the libraries loaded so far; it builds nothing)."""
    if os.environ.get("HYCOSIM_KERNEL") == "numpy":
        return "numpy", "HYCOSIM_KERNEL=numpy"
    if not _LOADED:
        return None, ""
    if any(lib is not None for lib in _LOADED.values()):
        return "c", ""
    return "numpy", ("no working C compiler (set CC, or install gcc or clang; on Windows "
                     "MinGW-w64 or clang)")
