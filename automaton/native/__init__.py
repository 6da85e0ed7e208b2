"""Compiled per-step kernels: the build that makes them and the buffers they use.

At a few instances numpy's cost per call (about 1 us) dominates a fleet
block's step: a block doing 10-40 array operations on arrays of a few
elements spends its time in calls, not arithmetic. Such a block may carry
the same arithmetic in C, one call per step for all instances, behind the
same block interface; its numpy path stays the reference (tests compare
both to 1e-12) and the fallback.

:func:`compile_library` compiles C sources on first use with the machine's
C compiler (``CC``, else ``cc`` or ``gcc``) into a per-user cache
(``$XDG_CACHE_HOME/hycosim``, named by a hash of the sources, flags and the
compiler's path, arguments and version, so an edit or another ``CC``
rebuilds it) and loads the library once per process; without a compiler it
returns ``None`` and blocks keep numpy. What it loads is verified: each
cached library's SHA-256 is checked before ``dlopen`` (a truncated or altered
file is rebuilt, with one line on stderr), each fresh build passes a
self-test against its numpy reference before use (a miscompiled one is not
used, with one line), and a compiler that hangs is stopped after
:data:`COMPILE_TIMEOUT_S` (numpy, with one line). :func:`status` tells
whether compiled kernels are in use and why not. Blocks take ``kernel = 'auto'`` (C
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
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Callable, Sequence, TypeVar

import numpy as np

from automaton.atomic import atomic_path, write_text
from automaton.exceptions import ParameterError

__all__ = ["compile_library", "typed", "choose", "check_kernel", "family_kernel", "status",
           "agree", "Buffers", "Call", "KERNELS", "COMPILE_TIMEOUT_S"]

KERNELS = ("auto", "c", "numpy")
K = TypeVar("K")
_HERE = Path(__file__).resolve().parent
_LOADED: dict[str, ctypes.CDLL | None] = {}


#: Seconds a compiler may take (``--version`` and each build); past it numpy is used.
COMPILE_TIMEOUT_S = 120.0
#: What the kernels of this process are: stem -> {"state", "reason"} (see :func:`status`).
_STATUS: dict[str, dict[str, str | None]] = {}
_COMPILERS: dict[str, tuple[list[str], str] | str] = {}


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hycosim"


def _notice(message: str) -> None:
    """One line on stderr: the kernels are not what they would normally be."""
    sys.stderr.write(f"hycosim: {message}\n")
    sys.stderr.flush()


def _timeout() -> float:
    try:
        return float(os.environ.get("HYCOSIM_CC_TIMEOUT", COMPILE_TIMEOUT_S))
    except ValueError:
        return COMPILE_TIMEOUT_S


def _cc_name() -> str:
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or ""


def _compiler() -> tuple[list[str], str] | str:
    """The C compiler command (``$CC``, which may carry arguments, else ``cc`` or ``gcc``)
    and its identity for the cache key (resolved path, arguments, ``--version``), or the
    reason there is none."""
    cc = _cc_name()
    if cc in _COMPILERS:
        return _COMPILERS[cc]
    words = shlex.split(cc) if cc else []
    exe = shutil.which(words[0]) if words else None
    found: tuple[list[str], str] | str
    if exe is None:
        found = f"no C compiler ({words[0]!r} is not on the PATH)" if words else \
            "no C compiler (set CC or install gcc)"
    else:
        cmd = [exe, *words[1:]]
        try:
            res = _run([*cmd, "--version"])
            version = res.stdout.decode(errors="replace").splitlines()[:1]
            found = (cmd, " ".join([os.path.realpath(exe), *words[1:], *version[:1]]))
        except subprocess.TimeoutExpired:
            found = f"the C compiler {cc!r} did not answer --version within {_timeout():g} s"
            _notice(f"{found}; numpy is used.")
        except OSError as exc:
            found = f"the C compiler {cc!r} cannot run: {exc.strerror or exc}"
    _COMPILERS[cc] = found
    return found


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    """Run the compiler with the time limit; on it, kill its whole process group (a
    compiler's own children, cc1 or a wrapper's, would keep the pipes open) and raise
    ``subprocess.TimeoutExpired``."""
    group = os.name == "posix"
    p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, start_new_session=group)
    try:
        out, err = p.communicate(timeout=_timeout())
    except subprocess.TimeoutExpired:
        if group:
            import signal

            os.killpg(p.pid, signal.SIGKILL)
        else:
            p.kill()
        p.communicate()
        raise
    return subprocess.CompletedProcess(cmd, p.returncode, out, err)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def status() -> dict:
    """Whether compiled kernels are in use in this process.

    Returns
    -------
    dict
        ``in_use`` (bool: at least one compiled kernel library is loaded),
        ``disabled`` (bool: ``HYCOSIM_KERNEL=numpy`` is set), ``compiler`` (the
        compiler's identity, or why there is none; None before any kernel was
        asked for) and ``libraries``: each kernel library asked for so far ->
        ``{"state": "compiled" or "numpy", "reason": why numpy, or None}``.
    """
    libs = {k: dict(v) for k, v in _STATUS.items()}
    cc = _COMPILERS.get(_cc_name())
    return {"in_use": any(v["state"] == "compiled" for v in libs.values()),
            "disabled": os.environ.get("HYCOSIM_KERNEL") == "numpy",
            "compiler": cc if isinstance(cc, str) or cc is None else cc[1],
            "libraries": libs}


def compile_library(stem: str, sources: Sequence[Path], headers: Sequence[Path] = (), *,
                    python: bool = False,
                    selftest: Callable[[], None] | None = None) -> ctypes.CDLL | None:
    """Build (once, cached) and load a shared library from C ``sources``.

    The cache entry is named by a hash of the sources, headers, flags and the
    compiler (its resolved path, arguments and ``--version``), so changing any of
    them (``CC`` included) builds a new one. Beside each library its SHA-256 is
    stored and checked before every ``dlopen``: a truncated or altered file is
    rebuilt (one line on stderr), never loaded. A fresh build runs ``selftest``
    (which compares the compiled kernels against their numpy reference and raises
    on a difference) before it is used; a build that fails it is not used and is
    remembered as bad for that compiler (one line; numpy serves). A compiler that
    does not finish within :data:`COMPILE_TIMEOUT_S` (``HYCOSIM_CC_TIMEOUT``) is
    stopped (one line; numpy serves). With ``python`` the sources use the Python C
    API: they are built against this interpreter's headers and loaded with
    :class:`ctypes.PyDLL` (calls keep the GIL).

    Returns
    -------
    ctypes.CDLL or None
        None without a usable compiler or cache folder, or when the build failed
        or its self-test; :func:`status` says why.
    """
    key = f"{stem}:{','.join(map(str, sources))}"
    if key in _LOADED:
        return _LOADED[key]
    lib, reason = None, None
    files = [*sources, *headers]
    cc = _compiler()
    if isinstance(cc, str):
        reason = cc
    elif not all(f.is_file() for f in files):
        reason = "its sources are missing"
    else:
        try:
            lib, reason = _build_and_load(key, stem, cc, sources, headers, python, selftest)
        except _NoBuild as exc:
            reason = str(exc)
        except OSError as exc:  # no usable cache folder
            reason = f"the kernel cache cannot be used: {exc.strerror or exc}"
    _LOADED[key] = lib
    _STATUS[stem] = {"state": "numpy" if lib is None else "compiled", "reason": reason}
    return lib


def _build_and_load(key: str, stem: str, cc: tuple[list[str], str], sources, headers,
                    python: bool, selftest) -> tuple[ctypes.CDLL | None, str | None]:
    # -O3 vectorises the small dense loops; no -ffast-math and no fused multiply-adds,
    # so each operation rounds as numpy's does.
    flags = ["-O3", "-ffp-contract=off", "-shared", "-fPIC"]
    if python:
        import sysconfig

        # the interpreter is part of the key: another Python gets its own build
        flags += [f"-I{sysconfig.get_paths()['include']}", f"-DHYCOSIM_PY={sys.hexversion}"]
    digest = hashlib.sha256("\n".join([cc[1], *flags]).encode() +
                            b"".join(f.read_bytes() for f in [*sources, *headers])
                            ).hexdigest()[:16]
    target = _cache_dir() / f"{stem}-{digest}.so"
    stamp, bad = target.with_suffix(".sha256"), target.with_suffix(".bad")
    load = ctypes.PyDLL if python else ctypes.CDLL
    if bad.is_file():
        why = bad.read_text(errors="replace").strip()
        _notice(f"the compiled kernel {stem!r} failed its self-test with this compiler "
                f"({why}); numpy is used (delete {bad} to try again).")
        return None, f"failed its self-test: {why}"
    if target.is_file():
        want = stamp.read_text().strip() if stamp.is_file() else None
        if want is not None and _sha256(target) == want:
            return load(str(target)), None
        if want is not None:  # (no stamp: another process is building it now)
            _notice(f"the cached kernel library {target} is damaged (its SHA-256 is not the "
                    f"one recorded); rebuilding it.")
    target.parent.mkdir(parents=True, exist_ok=True)
    includes = sorted({f"-I{h.parent}" for h in headers})
    # Build beside the target and rename: concurrent first uses never see a half-written
    # library, and the stamp, written last, vouches for a whole one.
    with atomic_path(target) as tmp:
        try:
            res = _run([*cc[0], *flags, *includes, *map(str, sources), "-o", str(tmp), "-lm"])
        except subprocess.TimeoutExpired:
            why = f"the C compiler did not finish within {_timeout():g} s"
            _COMPILERS[_cc_name()] = why  # the other kernels of this process do not wait
            _notice(f"{why} building the kernel {stem!r}; numpy is used.")
            tmp.unlink(missing_ok=True)
            raise _NoBuild(why) from None
        if res.returncode != 0:
            tmp.unlink(missing_ok=True)
            last = res.stderr.decode(errors="replace").strip().splitlines()[-1:]
            raise _NoBuild(f"the build failed: {last[0] if last else res.returncode}")
        lib = load(str(tmp))
        if selftest is not None:
            _LOADED[key] = lib  # the self-test's blocks ask for this library
            try:
                selftest()
            except Exception as exc:  # noqa: BLE001 - any difference or error: not used
                why = " ".join(str(exc).split())[:300] or type(exc).__name__
                write_text(bad, why)
                _notice(f"the freshly built kernel {stem!r} differs from its numpy reference "
                        f"({why}); it is not used, numpy is (compiler: {cc[1]}).")
                tmp.unlink()
                raise _NoBuild(f"failed its self-test: {why}") from None
            finally:
                del _LOADED[key]
        digest_so = _sha256(tmp)
    write_text(stamp, digest_so)
    return lib, None


class _NoBuild(OSError):
    """A build that gives no library (its reason in the message)."""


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


def agree(make: Callable[[str], object], inputs: Callable[[int], dict], steps: int, *,
          after: Callable[[object], np.ndarray] | None = None, h: float = 0.01,
          tol: float = 1e-9) -> None:
    """Drive the twins ``make("c")`` and ``make("numpy")`` of a block with the same
    ``inputs(k)`` for ``steps`` steps; raise ``ValueError`` at the first output (or
    ``after(block)``) that differs by more than ``tol`` (relative, 1 near zero).

    The self-test of a freshly built kernel library (see :func:`compile_library`).
    """
    c, n = make("c"), make("numpy")
    for b in (c, n):
        b.initialize(0.0)  # type: ignore[attr-defined]
    for k in range(steps):
        t = k * h
        u = inputs(k)
        for b in (c, n):
            for port, v in u.items():
                b.u[port] = np.array(v, dtype=float)  # type: ignore[attr-defined]
            b.output(t)  # type: ignore[attr-defined]
        pairs = [(f"output {p!r}", c.y[p], n.y[p]) for p in n.y]  # type: ignore[attr-defined]
        if after is not None:
            pairs.append(("state", after(c), after(n)))
        for what, x, ref in pairs:
            x, ref = np.asarray(x, float), np.asarray(ref, float)
            same = (x.shape == ref.shape and bool(np.all(
                (np.abs(x - ref) <= tol * np.maximum(1.0, np.abs(ref)))
                | (np.isnan(x) & np.isnan(ref)))))
            if not same:
                worst = float(np.nanmax(np.abs(x - ref))) if x.shape == ref.shape else None
                raise ValueError(f"{type(n).__name__} {what} at step {k}: compiled and numpy "
                                 f"differ (largest difference {worst})")
        for b in (c, n):
            b.do_step(t, h)  # type: ignore[attr-defined]


def _check_selftest() -> None:
    from ..master import _OutputCheck
    from ..block import Block

    rng = np.random.default_rng(0)
    for value in (rng.normal(size=(3, 2)), np.array([[1.0, 2.0], [np.nan, 0.0], [0.0, 1.0]]),
                  np.full((3, 2), np.inf)):
        errors: list[str | None] = []
        for kernel in ("c", "numpy"):
            b = Block("b", outputs={"y": (3, 2)})
            b.y["y"] = value
            try:
                _OutputCheck([b], kernel)(0.5, 3)
                errors.append(None)
            except Exception as exc:  # noqa: BLE001 - compared below
                errors.append(str(exc))
        if errors[0] != errors[1]:
            raise ValueError(f"the output check says {errors[0]!r}, numpy {errors[1]!r}")


def _family_selftest() -> None:
    from ..block import Block
    from ..diagram import Diagram
    from ..family import HybridFamily
    from ..hybrid import Edge
    from ..master import Master

    class Source(Block):  # guard signals crossing zero fast and slowly
        def output(self, t):
            self.y["g"] = np.sin(np.geomspace(40.0, 2.0, 5) * t + np.arange(5))[:, None]

    def guard(t, x, u):
        return u["g"][:, 0]

    edges = [Edge("A", "B", guard, +1, hysteresis=0.1), Edge("B", "A", guard, -1, dwell=0.05),
             Edge("B", "C", None, dwell=0.2, priority=1), Edge("C", "A", guard, +1)]
    runs = []
    for kernel in ("c", "numpy"):
        d = Diagram([Source("src", outputs={"g": (5, 1)}),
                     HybridFamily("fam", 5, ["A", "B", "C"], edges, "A", inputs={"g": (5, 1)},
                                  feedthrough=True, kernel=kernel)])
        d.connect("src.g", "fam.g")
        tr = Master(d, 0.01).run(1.5)
        runs.append((tr.modes["fam"].tolist(), [(j.t, j.instance, j.edge) for j in tr.jumps]))
    if runs[0] != runs[1]:
        raise ValueError("the compiled hybrid-family round gives other modes or jumps than "
                         "numpy's")


def check_kernel() -> ctypes.CDLL | None:
    """The compiled output check of :class:`automaton.master.Master` (``check.c``)."""
    lib = compile_library("check", [_HERE / "check.c"], python=True, selftest=_check_selftest)
    if lib is not None:
        f = lib.check_outputs
        f.restype, f.argtypes = ctypes.c_ssize_t, [ctypes.py_object, ctypes.c_void_p]
    return lib


def family_kernel() -> ctypes.CDLL | None:
    """The compiled round of :class:`automaton.family.HybridFamily` (``family.c``)."""
    lib = compile_library("family", [_HERE / "family.c"], selftest=_family_selftest)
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
