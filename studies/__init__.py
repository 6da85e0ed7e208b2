"""The ``hycosim`` command line, scenarios, the paper study, examples and benchmarks."""

from hycosim import __version__

__all__ = ["__version__", "version"]


def version() -> str:
    """hycosim's version (:data:`hycosim.__version__`, the one source pyproject.toml reads)."""
    return __version__
