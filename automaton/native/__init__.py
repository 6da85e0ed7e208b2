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

Calls go through ctypes with one argument, a pointer to a struct of named,
typed fields (a call with eighteen arguments costs three times one with one):
each kernel's fields are declared once (:class:`Signature`), and from that list
come both the :class:`ctypes.Structure` and the C struct of a generated header
the source includes (part of the build's hash), so a field cannot be misplaced;
the entry point takes a pointer to that structure only, and :meth:`Signature.bind`
checks every array (element type, C-contiguity, writeability) and every name.
Every call goes through :class:`Call`, which checks the kernel's return code
against its signature (:class:`KernelError` below it).

This module is the generic machinery only; it knows no block. A block's module
declares its kernels beside their numpy reference: the :class:`Library` (C sources
beside the block, signatures), the compiled twin (a :class:`Twin`, which owns its
:class:`Buffers` and their double-buffering and reads its reference's public
attributes only) and :func:`register`, with the self-test a fresh build runs; the
block calls :func:`accelerate`. A block's parameters that a kernel copies are
:class:`Frozen`. Every accelerated kernel is in :data:`REGISTRY`;
``HYCOSIM_KERNEL_OFF=name,...`` switches single ones off (:func:`switched_off`).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, NamedTuple, Sequence, TypeVar

import numpy as np
from hycosim.automaton.atomic import atomic_path, write_text
from hycosim.automaton.exceptions import KernelError, ParameterError, did_you_mean

if TYPE_CHECKING:
    from hycosim.automaton.block import Block

__all__ = ["compile_library", "compile_timeout", "compiler", "run_compiler", "choose",
           "switched_off", "status", "agree", "Accelerated", "Buffers", "Call", "Frozen",
           "Library", "Signature", "Twin",
           "accelerate", "header", "library", "register", "REGISTRY", "KERNELS",
           "COMPILE_TIMEOUT_S"]

KERNELS = ("auto", "c", "numpy")
K = TypeVar("K")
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


def compile_timeout() -> float:
    """Seconds a compiler may take: ``HYCOSIM_CC_TIMEOUT``, else :data:`COMPILE_TIMEOUT_S`."""
    try:
        return float(os.environ.get("HYCOSIM_CC_TIMEOUT", COMPILE_TIMEOUT_S))
    except ValueError:
        return COMPILE_TIMEOUT_S


_FOUND: dict[tuple[str | None, str | None], str] = {}


def _cc_name() -> str:
    """``$CC``, else ``cc`` or ``gcc`` on the PATH; the PATH search once per ``CC`` and
    ``PATH`` (it costs milliseconds, and every block's library load asks)."""
    key = (os.environ.get("CC"), os.environ.get("PATH"))
    if key not in _FOUND:
        _FOUND[key] = key[0] or shutil.which("cc") or shutil.which("gcc") or ""
    return _FOUND[key]


def compiler(cc: str | None = None) -> tuple[list[str], str] | str:
    """The C compiler command (``cc`` if given, else ``$CC``; either may carry arguments;
    else ``cc`` or ``gcc`` on the PATH) and its identity for the cache key (resolved path,
    arguments, ``--version``), or the reason there is none. Found once per name and
    process; ``--version`` gets the build's time limit (:data:`COMPILE_TIMEOUT_S`,
    ``HYCOSIM_CC_TIMEOUT``). The one finder of the project: the kernels' build and the
    FMUs' (:mod:`fmus.build`)."""
    name = cc if cc else _cc_name()
    key = name if not cc else f"cc={cc}"  # an explicit compiler: its own entry
    if key in _COMPILERS:
        return _COMPILERS[key]
    words = shlex.split(name) if name else []
    exe = shutil.which(words[0]) if words else None
    found: tuple[list[str], str] | str
    if exe is None:
        origin = "`cc`" if cc else "$CC"
        found = f"no C compiler: {words[0]!r} (from {origin}) is not on the PATH" if words \
            else "no C compiler: cc or gcc is not on the PATH"
    else:
        cmd = [exe, *words[1:]]
        try:
            res = run_compiler([*cmd, "--version"])
            version = res.stdout.decode(errors="replace").splitlines()[:1]
            found = (cmd, " ".join([os.path.realpath(exe), *words[1:], *version[:1]]))
        except subprocess.TimeoutExpired:
            found = (f"the C compiler {name!r} did not answer --version within "
                     f"{compile_timeout():g} s")
            _notice(f"{found}; numpy is used.")
        except OSError as exc:
            found = f"the C compiler {name!r} cannot run: {exc.strerror or exc}"
    _COMPILERS[key] = found
    return found


def run_compiler(cmd: list[str]) -> subprocess.CompletedProcess:
    """Run the compiler with the time limit (:data:`COMPILE_TIMEOUT_S`,
    ``HYCOSIM_CC_TIMEOUT``); on it, kill its whole process group (a compiler's own
    children, cc1 or a wrapper's, would keep the pipes open) and raise
    ``subprocess.TimeoutExpired``. Output captured (bytes)."""
    group = os.name == "posix"
    p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, start_new_session=group)
    try:
        out, err = p.communicate(timeout=compile_timeout())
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
                    generated: Mapping[str, str] | None = None, python: bool = False,
                    selftest: Callable[[], None] | None = None,
                    entries: Sequence[str] = ()) -> ctypes.CDLL | None:
    """Build (once, cached) and load a shared library from C ``sources``.

    ``generated`` maps header file names to their text (the kernels' argument structs,
    :func:`header`): they are written beside the build and are part of its hash.
    The cache entry is named by a hash of the sources, headers, flags and the
    compiler (its resolved path, arguments and ``--version``), so changing any of
    them (``CC`` included) builds a new one. Beside each library its SHA-256 is
    stored and checked before every ``dlopen``: a truncated or altered file is
    rebuilt (one line on stderr), never loaded; so is a cached one that does not load or
    lacks one of ``entries`` (its entry points: another library put in its place with
    its stamp, a non-UTF-8 stamp). A fresh build runs ``selftest``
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
    cc = compiler()
    if isinstance(cc, str):
        reason = cc
    elif not all(f.is_file() for f in files):
        reason = "its sources are missing"
    else:
        try:
            lib, reason = _build_and_load(key, stem, cc, sources, headers, dict(generated or {}),
                                          python, selftest, tuple(entries))
        except _NoBuild as exc:
            reason = str(exc)
        except OSError as exc:  # no usable cache folder
            reason = f"the kernel cache cannot be used: {exc.strerror or exc}"
    _LOADED[key] = lib
    _STATUS[stem] = {"state": "numpy" if lib is None else "compiled", "reason": reason}
    return lib


def _build_and_load(key: str, stem: str, cc: tuple[list[str], str], sources, headers,
                    generated: dict[str, str], python: bool, selftest,
                    entries: tuple[str, ...] = ()) -> tuple[ctypes.CDLL | None, str | None]:
    # -O3 vectorises the small dense loops; no -ffast-math and no fused multiply-adds,
    # so each operation rounds as numpy's does.
    flags = ["-O3", "-ffp-contract=off", "-shared", "-fPIC"]
    if python:
        import sysconfig

        # the interpreter is part of the key: another Python gets its own build
        flags += [f"-I{sysconfig.get_paths()['include']}", f"-DHYCOSIM_PY={sys.hexversion}"]
    digest = hashlib.sha256("\n".join([cc[1], *flags]).encode() +
                            b"".join(f.read_bytes() for f in [*sources, *headers]) +
                            "".join(f"{k}\n{v}" for k, v in sorted(generated.items())).encode()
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
        # (a stamp that is not UTF-8 is damaged like one of another digest)
        want = stamp.read_text(errors="replace").strip() if stamp.is_file() else None
        if want is not None and _sha256(target) == want:
            try:
                lib = load(str(target))
            except OSError as exc:  # its stamp vouches for a file that is no library
                why = f"it does not load: {' '.join(str(exc).split())}"
            else:
                missing = [e for e in entries if not hasattr(lib, e)]
                if not missing:
                    return lib, None
                why = f"it lacks {', '.join(missing)}: another library in its place"
            _notice(f"the cached kernel library {target} cannot be used ({why}); rebuilding "
                    f"it.")
        elif want is not None:  # (no stamp: another process is building it now)
            _notice(f"the cached kernel library {target} is damaged (its SHA-256 is not the "
                    f"one recorded); rebuilding it.")
    target.parent.mkdir(parents=True, exist_ok=True)
    includes = sorted({f"-I{h.parent}" for h in headers})
    if generated:  # the generated headers, in a folder of this build's own
        gen = target.with_suffix(".include")
        gen.mkdir(exist_ok=True)
        for name, text in generated.items():
            write_text(gen / name, text)
        includes.append(f"-I{gen}")
    # Build beside the target and rename: concurrent first uses never see a half-written
    # library, and the stamp, written last, vouches for a whole one.
    with atomic_path(target) as tmp:
        try:
            res = run_compiler([*cc[0], *flags, *includes, *map(str, sources), "-o", str(tmp),
                                "-lm"])
        except subprocess.TimeoutExpired:
            why = f"the C compiler did not finish within {compile_timeout():g} s"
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


_SCALARS = {"int": ctypes.c_int, "int64_t": ctypes.c_int64, "double": ctypes.c_double}
_POINTEES = {"double": np.dtype(np.float64), "int64_t": np.dtype(np.int64),
             "int8_t": np.dtype(np.int8), "uint8_t": np.dtype(np.uint8)}


class Field(NamedTuple):
    """One named argument of a kernel: its C type and whether it may be NULL."""

    name: str
    ctype: str       #: ``int``, ``int64_t``, ``double`` or a pointer such as ``const double *``
    pointer: bool
    const: bool
    optional: bool   #: a pointer that may be ``None`` (NULL)


class Signature:
    """The named, typed arguments of one kernel entry point, declared once.

    ``Signature("k_scale", "int n; double a; const double *x; double *y; "
    "const int8_t *mask?")`` declares ``int k_scale(const struct k_scale_args *)``;
    a ``?`` after a pointer's name lets it be ``None`` (NULL); ``PyObject *name`` is a
    Python object (for a source that uses the Python C API). From it come the
    :class:`ctypes.Structure` the entry point takes (:attr:`struct`) and the C struct
    definition (:meth:`c_declaration`, written into the generated header the C source
    includes, so both sides read one list). :meth:`bind` makes a :class:`Call`.

    The entry point returns an int: a count, an index or 0. ``lowest`` is the smallest
    value that is a result (0 by default; -1 for a kernel whose "none" is -1); anything
    below it is the kernel refusing its arguments (sizes past its stack buffers, say),
    and :class:`Call` raises :class:`KernelError` for it, so no caller checks codes.
    """

    def __init__(self, entry: str, fields: str, *, lowest: int = 0):
        self.entry = entry
        self.lowest = lowest
        self.fields: list[Field] = []
        for decl in (d.strip() for d in fields.split(";")):
            if not decl:
                continue
            words = decl.replace("*", " * ").split()
            optional = words[-1].endswith("?")
            name = words[-1].rstrip("?")
            const = words[0] == "const"
            base = words[1] if const else words[0]
            pointer = "*" in words
            if base == "PyObject" and pointer and not const and not optional:
                # a Python object, for a source built against the C API (``python=True``)
                self.fields.append(Field(name, "PyObject *", True, False, False))
                continue
            if (base not in _POINTEES if pointer else base not in _SCALARS) or \
                    (optional and not pointer) or not name.isidentifier():
                raise ParameterError(f"kernel {entry!r}: cannot declare {decl!r} (a field is "
                                     f"'[const] T *name[?]' with T in {sorted(_POINTEES)} or "
                                     f"'T name' with T in {sorted(_SCALARS)}).")
            self.fields.append(Field(name, f"{'const ' if const else ''}{base}"
                                     f"{' *' if pointer else ''}", pointer, const, optional))
        self.names = {f.name: f for f in self.fields}
        self._fast: dict[int, tuple] = {}  # per library: (library, its untyped entry point)
        if len(self.names) != len(self.fields):
            raise ParameterError(f"kernel {entry!r}: a field name is declared twice.")
        self.struct = type(f"{entry}_args", (ctypes.Structure,), {
            "__slots__": (),  # a misspelt field is refused, not added
            "_fields_": [(f.name, ctypes.py_object if f.ctype == "PyObject *" else
                          ctypes.c_void_p if f.pointer else _SCALARS[f.ctype])
                         for f in self.fields]})

    def c_declaration(self) -> str:
        """The C struct and the entry point's prototype."""
        body = "".join(f"    {f.ctype}{'' if f.pointer else ' '}{f.name};\n"
                       for f in self.fields)
        return (f"struct {self.entry}_args {{\n{body}}};\n"
                f"int {self.entry}(const struct {self.entry}_args *a);\n")

    def entry_point(self, lib: ctypes.CDLL):
        """``lib``'s entry point, declared to take a pointer to :attr:`struct` only."""
        fn = getattr(lib, self.entry)
        fn.restype, fn.argtypes = ctypes.c_int, [ctypes.POINTER(self.struct)]
        return fn

    def bind(self, lib: ctypes.CDLL, **values) -> "Call":
        """A :class:`Call` of this kernel of ``lib`` with every field given by name."""
        unknown = sorted(set(values) - set(self.names))
        if unknown:
            raise ParameterError(f"kernel {self.entry!r} has no argument {unknown[0]!r}"
                                 f"{did_you_mean(unknown[0], list(self.names))}; its arguments: "
                                 f"{list(self.names)}.")
        missing = [n for n in self.names if n not in values]
        if missing:
            raise ParameterError(f"kernel {self.entry!r}: argument {missing[0]!r} is not given "
                                 f"(every argument is named; None for an optional pointer).")
        # The call itself passes the address of the struct it made from this signature
        # (so of this type by construction) through an untyped alias of the same entry
        # point: 0.13 us a call instead of 0.21 us through the typed pointer's check. Both
        # are made once per library (a native step binds dozens of calls per run).
        fast = self._fast.get(id(lib))
        if fast is None or fast[0] is not lib:
            self.entry_point(lib)  # the typed entry point (a pointer to this struct only)
            fn = lib[self.entry]
            fn.restype, fn.argtypes = ctypes.c_int, [ctypes.c_void_p]
            fast = self._fast[id(lib)] = (lib, fn)
        return Call(self, fast[1], values)

    def check(self, name: str, value) -> int | float:
        """The struct word for ``value`` of field ``name`` (an array's address), checked:
        an array of the declared element type, C-contiguous, writeable unless const."""
        f = self.names[name]
        if not f.pointer or f.ctype == "PyObject *":
            return value
        if value is None:
            if not f.optional:
                raise ParameterError(f"kernel {self.entry!r}: argument {name!r} ({f.ctype}) "
                                     f"may not be NULL; got None.")
            return 0
        want = _POINTEES[f.ctype.replace("const ", "")[:-2]]
        if not isinstance(value, np.ndarray) or value.dtype != want:
            got = value.dtype if isinstance(value, np.ndarray) else type(value).__name__
            raise ParameterError(f"kernel {self.entry!r}: argument {name!r} ({f.ctype}) must be "
                                 f"a {want} array; got {got}.")
        if not value.flags.c_contiguous:
            raise ParameterError(f"kernel {self.entry!r}: argument {name!r} must be "
                                 f"C-contiguous; got strides {value.strides} for shape "
                                 f"{value.shape}.")
        if not f.const and not value.flags.writeable:
            raise ParameterError(f"kernel {self.entry!r}: argument {name!r} ({f.ctype}) is "
                                 f"written by the kernel; got a read-only array.")
        return value.__array_interface__["data"][0]  # (``.ctypes.data`` costs 20 times more)


def header(signatures: Sequence[Signature], guard: str) -> str:
    """The generated C header of ``signatures`` (included by the kernels' source)."""
    body = "\n".join(s.c_declaration() for s in signatures)
    return (f"/* Generated from the kernels' Python declarations (automaton.native.Signature); "
            f"do not edit. */\n#ifndef {guard}\n#define {guard}\n#include <stdint.h>\n\n"
            f"{body}\n#endif\n")


#: per untyped entry point (by id, with the object, so a reused id is not taken for it):
#: its address
_ENTRIES: dict[int, tuple[Any, int]] = {}


class Call:
    """One kernel call with its arguments bound by name (:meth:`Signature.bind`).

    The arrays are kept alive here and are read by address, so an array bound to a
    call is written in place, never replaced; :meth:`set` rebinds a field (checked).
    A scalar that changes between steps is set by name on :attr:`args` (the ctypes
    struct: a misspelt name or a wrong type raises). ``call()`` runs the kernel and
    returns its int, raising :class:`KernelError` for a code below the signature's
    ``lowest`` (the one place return codes are checked).
    """

    def __init__(self, signature: Signature, fn, values: Mapping):
        self.signature, self._fn = signature, fn
        self.args = signature.struct()
        self._keep: dict[str, object] = {}
        self._ref = ctypes.addressof(self.args)
        self._lowest = signature.lowest
        self.set(**values)

    def set(self, **values) -> None:
        """Bind fields by name (arrays checked as in :meth:`Signature.bind`)."""
        sig = self.signature
        for name, v in values.items():
            if name not in sig.names:
                raise ParameterError(f"kernel {sig.entry!r} has no argument {name!r}"
                                     f"{did_you_mean(name, list(sig.names))}.")
            setattr(self.args, name, sig.check(name, v))
            self._keep[name] = v

    @property
    def entry_address(self) -> int:
        """The address of the kernel's entry point (a native step calls it directly:
        :mod:`automaton.chain`)."""
        got = _ENTRIES.get(id(self._fn))  # (cast: ~1 us; one address per entry point)
        if got is None or got[0] is not self._fn:
            got = _ENTRIES[id(self._fn)] = (self._fn, int(ctypes.cast(
                self._fn, ctypes.c_void_p).value or 0))
        return got[1]

    @property
    def args_address(self) -> int:
        """The address of the call's argument struct (stable for the call's life)."""
        return self._ref

    def field_address(self, name: str) -> int:
        """The address of the struct's scalar field ``name`` (a native step writes the
        step's time there)."""
        sig = self.signature
        if name not in sig.names or sig.names[name].pointer:
            raise ParameterError(f"kernel {sig.entry!r} has no scalar argument {name!r}.")
        return self._ref + getattr(type(self.args), name).offset

    def __call__(self) -> int:
        # the one call point of every kernel: a code below the signature's lowest result
        # is the kernel refusing its arguments, never a result
        r = self._fn(self._ref)
        if r < self._lowest:
            raise KernelError(f"kernel {self.signature.entry!r} refused its arguments (it "
                              f"returned {r}; its results are >= {self._lowest}): a caller "
                              f"passed sizes past its buffers.")
        return r


class Frozen:
    """A block parameter its kernel object copies when the block is built: read as an
    attribute, set once (in ``__init__``); setting it again is refused, so a change can
    never reach the numpy path and silently miss the compiled one."""

    def __set_name__(self, owner, name: str) -> None:
        self.name = name

    def __get__(self, obj, cls=None):
        if obj is None:
            return self
        try:
            return obj.__dict__[self.name]
        except KeyError:
            raise AttributeError(self.name) from None

    def __set__(self, obj, value) -> None:
        if self.name in obj.__dict__:
            raise ParameterError(f"`{self.name}` of {type(obj).__name__} "
                                 f"{getattr(obj, 'name', '')!r} is fixed when the block is "
                                 f"built (its kernel holds a copy); build a new block instead.")
        obj.__dict__[self.name] = value


class Library:
    """A compiled kernel library, declared once where its kernels' blocks live.

    ``Library("mixer", [HERE / "native" / "mixer.c"], [SIG], headers=[...])``: the C
    ``sources`` (and ``headers`` they include, part of the build's hash) and the
    :class:`Signature` of each entry point, whose structs go into the generated header
    ``<stem>_args.h`` the sources include. :meth:`load` builds it once (cached) and
    returns it, or ``None`` without a compiler; a fresh build first runs the self-tests
    of the kernels registered on it (:func:`register`), so a miscompiled one is not used.
    """

    def __init__(self, stem: str, sources: Sequence[Path], signatures: Sequence[Signature],
                 headers: Sequence[Path] = (), *, python: bool = False) -> None:
        self.stem, self.sources, self.headers = stem, list(sources), list(headers)
        self.signatures = {s.entry: s for s in signatures}
        self.python = python
        self.selftests: list[Callable[[], None]] = []

    def __getitem__(self, entry: str) -> Signature:
        """The signature of entry point ``entry``."""
        return self.signatures[entry]

    def header(self) -> str:
        """The generated ``<stem>_args.h``: the struct of every entry point."""
        guard = "".join(c if c.isalnum() else "_" for c in self.stem.upper())
        return header(list(self.signatures.values()), f"HYCOSIM_{guard}_ARGS_H")

    def load(self) -> ctypes.CDLL | None:
        """The library (built and self-tested on first use), or ``None``; see
        :func:`compile_library`."""
        key = f"{self.stem}:{','.join(map(str, self.sources))}"
        if key in _LOADED:  # (before the header is generated: every block's build asks)
            return _LOADED[key]
        tests = list(self.selftests)

        def selftest() -> None:
            for test in tests:
                test()

        return compile_library(self.stem, self.sources, self.headers, python=self.python,
                               generated={f"{self.stem}_args.h": self.header()},
                               selftest=selftest if tests else None,
                               entries=tuple(self.signatures))


@dataclass(frozen=True)
class Accelerated:
    """A registered accelerated kernel: the name ``HYCOSIM_KERNEL_OFF`` knows it by, its
    library, its entry points, the numpy reference it is the twin of (a dotted name) and
    the compiled twin class (``twin(reference, lib)``; None for a kernel its block binds
    itself)."""

    name: str
    library: Library
    entries: tuple[str, ...]
    reference: str
    twin: Callable | None = None


#: Every accelerated kernel, by name (``tests/components/test_kernels.py`` checks each against its
#: numpy reference; ``studies/benchmarks/kernel_worth.py`` measures each). Filled by the
#: blocks' own modules as they are imported (:func:`register`).
REGISTRY: dict[str, Accelerated] = {}


def register(name: str, library: Library, entries: Sequence[str], reference: str, *,
             twin: Callable | None = None,
             selftest: Callable[[], None] | None = None) -> Accelerated:
    """Add an accelerated kernel to :data:`REGISTRY`: done by the module of the block
    that uses it, beside its numpy reference. ``selftest`` (compiled against numpy,
    raising on a difference; :func:`agree`) runs on each fresh build of ``library``."""
    missing = [e for e in entries if e not in library.signatures]
    if missing:
        raise ParameterError(f"kernel {name!r}: entry point {missing[0]!r} is not declared in "
                             f"library {library.stem!r} (it has {sorted(library.signatures)}).")
    if selftest is not None and selftest not in library.selftests:
        library.selftests.append(selftest)
    REGISTRY[name] = acc = Accelerated(name, library, tuple(entries), reference, twin)
    return acc


def library(name: str, kernel: str = "auto") -> ctypes.CDLL | None:
    """The loaded library of the registered kernel ``name`` for a block's ``kernel``
    choice (:func:`choose`), or ``None`` (numpy)."""
    return choose(kernel, REGISTRY[name].library.load, name)


def accelerate(name: str, kernel: str, reference: K) -> K:
    """The kernel object a block calls: the compiled twin of its numpy kernel object
    ``reference`` (the :attr:`Accelerated.twin` registered as ``name``) when ``kernel``
    ('auto', 'c', 'numpy'), ``HYCOSIM_KERNEL`` and ``HYCOSIM_KERNEL_OFF`` allow it and a
    compiler is there, else ``reference`` itself."""
    acc = REGISTRY[name]
    lib = choose(kernel, acc.library.load, name)
    if lib is None or acc.twin is None:
        return reference
    return acc.twin(reference, lib)


class Twin:
    """The base of a compiled twin: the numpy kernel object it is built from
    (:attr:`reference`, whose public attributes it reads as its own) and the library.

    A twin has the methods of its reference and owns what the C calls need: the calls
    (:meth:`bind`, fields by name), the buffers they point to (:class:`Buffers`), the
    output buffers used in turn and the copies that keep those addresses stable. It
    reads its reference's public attributes only.
    """

    def __init__(self, reference, lib: ctypes.CDLL, library: Library) -> None:
        self.reference, self._lib, self._library = reference, lib, library

    def bind(self, entry: str, **values) -> "Call":
        """A call of entry point ``entry`` with every field given by name."""
        return self._library[entry].bind(self._lib, **values)

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.reference, name)


def switched_off(name: str | None) -> bool:
    """Whether the accelerated kernel ``name`` is switched off alone in this process
    (``HYCOSIM_KERNEL_OFF=mixer,position``, a comma-separated list of :data:`REGISTRY`
    names; read when a block is built)."""
    off = os.environ.get("HYCOSIM_KERNEL_OFF") or ""
    return name is not None and name in {w.strip() for w in off.split(",")}


def choose(kernel: str, loader: Callable[[], K | None], name: str | None = None) -> K | None:
    """The library for a block's ``kernel`` choice: ``'auto'`` (``loader()``, unless
    ``HYCOSIM_KERNEL=numpy`` is set or the kernel ``name`` is listed in
    ``HYCOSIM_KERNEL_OFF``), ``'c'`` (required) or ``'numpy'`` (None)."""
    if kernel not in KERNELS:
        raise ParameterError(f"`kernel` must be 'auto', 'c' or 'numpy'; got {kernel!r}.")
    if kernel == "numpy" or (kernel == "auto" and (os.environ.get("HYCOSIM_KERNEL") == "numpy"
                                                   or switched_off(name))):
        return None
    lib = loader()
    if kernel == "c" and lib is None:
        raise ParameterError("`kernel` = 'c' needs the compiled kernels, which could not be "
                             "built here (no C compiler found: set CC or install gcc; or the "
                             "build failed); use kernel='auto' or 'numpy'.")
    return lib


_B = TypeVar("_B", bound="Block")


def agree(make: Callable[[str], _B], inputs: Callable[[int], dict], steps: int, *,
          after: Callable[[_B], np.ndarray] | None = None, h: float = 0.01,
          tol: float = 1e-9) -> None:
    """Drive the twins ``make("c")`` and ``make("numpy")`` of a block with the same
    ``inputs(k)`` for ``steps`` steps; raise ``ValueError`` at the first output (or
    ``after(block)``) that differs by more than ``tol`` (relative, 1 near zero).

    The self-test of a freshly built kernel library (see :func:`compile_library`).
    """
    c, n = make("c"), make("numpy")
    for b in (c, n):
        b.initialize(0.0)
    for k in range(steps):
        t = k * h
        u = inputs(k)
        for b in (c, n):
            for port, v in u.items():
                b.u[port] = np.array(v, dtype=float)
            b.output(t)
        pairs = [(f"output {p!r}", c.y[p], n.y[p]) for p in n.y]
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
            b.do_step(t, h)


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

    if TYPE_CHECKING:  # an owner may keep views of its buffers here too (b.zrow = b.Zs[0])
        def __setattr__(self, name: str, value: np.ndarray | None) -> None: ...

