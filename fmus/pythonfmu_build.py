"""Export the Python quadrotor (``fmus/pythonfmu/quadrotor_py.py``) as an FMU
with pythonfmu: ``python -m fmus.pythonfmu_build [--out DIR]``."""

from __future__ import annotations

import argparse
from pathlib import Path

from hycosim.automaton.exceptions import HycosimError

__all__ = ["build_python_fmu"]

SCRIPT = Path(__file__).parent / "pythonfmu" / "quadrotor_py.py"


def build_python_fmu(out: str | Path | None = None) -> Path:
    """Build ``QuadrotorPy.fmu`` into ``out`` (default ``fmus/build``); return its path."""
    try:
        from pythonfmu.builder import FmuBuilder
    except ImportError:
        raise HycosimError("exporting a Python plant needs pythonfmu: "
                           "pip install 'hycosim[pythonfmu]'") from None
    out = Path(out) if out is not None else Path(__file__).parent / "build"
    out.mkdir(parents=True, exist_ok=True)
    return Path(FmuBuilder.build_FMU(SCRIPT, dest=out))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None)
    print(build_python_fmu(ap.parse_args().out))
