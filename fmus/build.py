"""Build our FMUs (FMI 2.0 and 3.0) from C: the quadrotor plant (``build_fmu``; its
equations in ``components/quadrotor/native``, its variables in :data:`VARIABLES`) and every model
of :mod:`fmus.models` (``build_model``).

For each model one table of variables generates both ``modelDescription.xml``
files and the C variable table read by the generic wrappers in ``fmus/common``
(:mod:`fmus.generate`; the quadrotor's table is :data:`fmus.models.QUADROTOR_VARIABLES`,
re-exported here as ``VARIABLES``); the C sources are compiled with the machine's C compiler
against the FMI headers that fmpy ships (no download) and zipped into
``fmus/build/`` (or the folder given).
"""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

from hycosim.automaton.exceptions import HycosimError, ParameterError, did_you_mean
from hycosim.automaton.native import compile_timeout, compiler, run_compiler
from hycosim.components.quadrotor.native import SOURCE_DIR

from . import generate
from .models import MODELS
from .models import QUADROTOR_TOKEN as TOKEN
from .models import QUADROTOR_VARIABLES as VARIABLES

__all__ = [
    "BUILD_DIR",
    "MODEL_IDENTIFIER",
    "SOURCE_DIR",
    "TOKEN",
    "VARIABLES",
    "build_fmu",
    "build_model",
    "check_library",
    "entry_points",
]

BUILD_DIR = Path(__file__).parent / "build"
MODEL_IDENTIFIER = "quadrotor"


def _platform_dir(fmi: int) -> str:
    machine = platform.machine().lower()
    system = platform.system()
    if system != "Linux":
        raise HycosimError(f"building FMUs is supported on Linux only here; got {system}.")
    if fmi <= 2:
        return "linux64" if machine in ("x86_64", "amd64", "aarch64", "arm64") else "linux32"
    arch = {"amd64": "x86_64", "arm64": "aarch64"}.get(machine, machine)
    return f"{arch}-linux"


def _headers() -> Path:
    import fmpy

    inc = Path(fmpy.__file__).parent / "c-code"
    if not (inc / "fmi2Functions.h").is_file():
        raise HycosimError(f"fmpy's FMI headers were not found in {inc}.")
    return inc


def _compiler(cc: str | None) -> list[str]:
    """The compiler command: ``cc``, else ``$CC`` (either may carry arguments), else
    ``cc`` or ``gcc`` on the PATH (:func:`automaton.native.compiler`, the kernels'
    finder, with its cache and time limit)."""
    found = compiler(cc)
    if isinstance(found, str):
        raise HycosimError(f"{found}; install gcc or set CC to a C compiler.")
    return found[0]


def entry_points(fmi: int, ident: str, cs: bool = True) -> list[str]:
    """The FMI functions a built library must export for an FMU of FMI ``fmi`` with the
    model identifier ``ident``, co-simulation (``cs``) or model exchange (FMI 1.0 prefixes
    them with ``ident``)."""
    if fmi == 1:
        return [f"{ident}_fmiGetVersion", f"{ident}_fmiInstantiateSlave",
                f"{ident}_fmiDoStep", f"{ident}_fmiFreeSlaveInstance"]
    if fmi == 2:
        return ["fmi2GetVersion", "fmi2Instantiate", "fmi2FreeInstance", "fmi2GetReal",
                "fmi2DoStep" if cs else "fmi2GetDerivatives"]
    return ["fmi3GetVersion", "fmi3FreeInstance", "fmi3GetFloat64",
            *(["fmi3InstantiateCoSimulation", "fmi3DoStep"] if cs else
              ["fmi3InstantiateModelExchange", "fmi3GetContinuousStateDerivatives"])]


#: Loads a library in a process of its own and prints the names it lacks (a library a
#: compiler botched may crash the process that maps it; never this one).
_LOAD_CHECK = ("import ctypes, sys\nlib = ctypes.CDLL(sys.argv[1])\n"
               "print(' '.join(n for n in sys.argv[2:] if not hasattr(lib, n)))\n")


def check_library(lib: Path, names: list[str], what: str, cc: str) -> None:
    """Refuse what the compiler ``cc`` made for ``what``: no file or an empty one, one
    that does not load (in a child process, within the compiler's time limit), or one
    that lacks one of the FMI functions ``names``; one :class:`HycosimError` line naming
    the compiler each time."""
    import signal
    import sys

    by = f"the C compiler {cc!r}"
    if not lib.is_file() or lib.stat().st_size == 0:
        raise HycosimError(f"{what}: {by} reported success but wrote "
                           f"{'an empty' if lib.is_file() else 'no'} library {lib.name}; "
                           f"check that compiler (CC).")
    try:
        res = subprocess.run([sys.executable, "-c", _LOAD_CHECK, str(lib), *names],
                             capture_output=True, timeout=compile_timeout(),
                             stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise HycosimError(f"{what}: the library {by} made did not load within "
                           f"{compile_timeout():g} s (HYCOSIM_CC_TIMEOUT)") from None
    if res.returncode != 0:
        if res.returncode < 0:
            why = f"loading it died of {signal.Signals(-res.returncode).name}"
        else:
            lines = res.stderr.decode(errors="replace").strip().splitlines()
            why = lines[-1].replace(f"{lib}: ", "") if lines else f"exit {res.returncode}"
        raise HycosimError(f"{what}: the library {by} made does not load ({why}); check "
                           f"that compiler (CC).")
    missing = res.stdout.decode(errors="replace").split()
    if missing:
        raise HycosimError(f"{what}: the library {by} made does not export "
                           f"{', '.join(missing)}; check that compiler (CC).")


def _failed(what: str, cc: str, res: subprocess.CompletedProcess, cmd: list[str]) -> str:
    """A failed compile in words: the compiler, its exit code and first error on the
    first line, then its whole stderr (its last 40 lines) and the command."""
    err = res.stderr.decode(errors="replace").strip().splitlines()
    first = next((x.strip() for x in err if "error" in x.lower()), err[0].strip() if err
                 else "no message on stderr")
    tail = "\n".join(err[-40:])
    return (f"{what}: the C compiler {cc!r} failed (exit {res.returncode}): {first}\n"
            f"{tail}\ncommand: {' '.join(cmd)}")


def _package(target: Path, fmi: int, ident: str, sources: list[Path], includes: list[Path],
             md: str, cc: str | None, extra: dict[str, str] | None = None,
             exports: list[str] | None = None) -> Path:
    """Compile ``sources`` into ``binaries/<platform>/<ident>.so``, check it
    (:func:`check_library`: it loads and exports ``exports``, by default the FMI
    functions of a co-simulation FMU), add the modelDescription and the sources, zip
    into ``target``. The ``.fmu`` is written under a temporary name and renamed into
    place, so a concurrent or interrupted build never leaves a truncated FMU; a failed
    build leaves no folder it created."""
    out = target.parent
    made = [d for d in (out, *out.parents) if not d.exists()]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"`out` {str(out)!r} cannot be created: "
                             f"{exc.strerror or exc}.") from None
    try:
        return _build(target, fmi, ident, sources, includes, md, cc, extra,
                      exports if exports is not None else entry_points(fmi, ident))
    except BaseException:
        for d in made:  # innermost first; a folder something else came into stays
            try:
                d.rmdir()
            except OSError:
                break
        raise


def _build(target: Path, fmi: int, ident: str, sources: list[Path], includes: list[Path],
           md: str, cc: str | None, extra: dict[str, str] | None, exports: list[str]) -> Path:
    out = target.parent
    cc_cmd = _compiler(cc)
    what = f"compiling the FMI {fmi} FMU {ident!r}"
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        src = root / "sources"
        src.mkdir()
        for name, text in (extra or {}).items():
            (src / name).write_text(text)
        bindir = root / "binaries" / _platform_dir(fmi)
        bindir.mkdir(parents=True)
        lib = bindir / f"{ident}.so"
        cmd = [*cc_cmd, "-O2", "-shared", "-fPIC", "-Wall", f"-I{_headers()}", f"-I{src}"]
        cmd += [f"-I{d}" for d in includes] + [str(p) for p in sources]
        cmd += [str(src / n) for n in (extra or {}) if n.endswith(".c")]
        cmd += ["-o", str(lib), "-lm"]
        try:  # with the kernels' time limit (HYCOSIM_CC_TIMEOUT)
            res = run_compiler(cmd)
        except subprocess.TimeoutExpired:
            raise HycosimError(f"{what}: the C compiler did not finish within "
                               f"{compile_timeout():g} s (HYCOSIM_CC_TIMEOUT)") from None
        if res.returncode != 0:
            raise HycosimError(_failed(what, " ".join(cc_cmd), res, cmd))
        check_library(lib, exports, what, " ".join(cc_cmd))
        (root / "modelDescription.xml").write_text(md)
        for p in sources:
            shutil.copy(p, src / p.name)
        for d in includes:
            for h in d.glob("*.h"):
                shutil.copy(h, src / h.name)
        part = out / f".{target.name}.tmp-{os.getpid()}"
        try:
            with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
                for p in sorted(root.rglob("*")):
                    if p.is_file():
                        z.write(p, p.relative_to(root).as_posix())
            os.replace(part, target)
        finally:
            part.unlink(missing_ok=True)
    return target


def _check_fmi(fmi, allowed=(2, 3)) -> int:
    if fmi not in allowed:
        raise ParameterError(f"`fmi` must be {' or '.join(map(str, allowed))}; got {fmi!r}.")
    return fmi


def build_fmu(fmi: int = 2, out: str | Path | None = None, cc: str | None = None) -> Path:
    """Compile and zip the quadrotor FMU for FMI ``fmi`` (2 or 3); return its path.

    The compiler is ``cc``, else ``$CC``, else ``cc`` or ``gcc`` on the PATH; the
    ``.fmu`` is written under a temporary name and renamed into place.
    """
    return build_model("quadrotor", fmi, out, cc)


def build_model(name: str, fmi: int = 2, out: str | Path | None = None,
                cc: str | None = None) -> Path:
    """Compile and zip the model ``name`` of :data:`fmus.models.MODELS` for FMI ``fmi``
    (1: FMI 1.0 co-simulation, 2, 3); return the path of ``<name>-fmi<fmi>.fmu`` in
    ``out`` (default ``fmus/build``)."""
    if name not in MODELS:
        raise ParameterError(f"`name`: unknown test model {name!r}"
                             f"{did_you_mean(name, MODELS)}; models: {sorted(MODELS)}.")
    _check_fmi(fmi, (1, 2, 3))
    spec = MODELS[name]
    if fmi == 1 and not spec.cs:
        raise ParameterError(f"`fmi` = 1 builds co-simulation FMUs; the model {name!r} is "
                             f"model exchange only.")
    if fmi not in spec.fmi_versions:
        raise ParameterError(f"`fmi` must be {' or '.join(map(str, spec.fmi_versions))} for the "
                             f"model {name!r} (it uses FMI 3.0 features); got {fmi}.")
    out = Path(out) if out is not None else BUILD_DIR
    here = Path(__file__).parent
    common = here / "common"
    h, c = generate.c_tables(spec)
    dirs = [here / d for d in spec.c_dirs]
    sources = [common / "store.c", common / f"fmi{fmi}.c", here / "models" / name / "model.c"]
    sources += [p for d in dirs for p in sorted(d.glob("*.c"))]
    return _package(out / f"{name}-fmi{fmi}.fmu", fmi, name, sources, [common, *dirs],
                    {1: generate.md1, 2: generate.md2, 3: generate.md3}[fmi](spec), cc,
                    {"vars.h": h, "vars.c": c}, entry_points(fmi, name, spec.cs))
