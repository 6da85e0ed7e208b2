"""The ``hycosim`` command line, scenarios, the paper study, examples and benchmarks."""

__all__ = ["__version__", "version"]

#: hycosim's version: the one source, which pyproject.toml reads (``tool.setuptools.dynamic``).
__version__ = "0.1.0"


def version() -> str:
    """hycosim's version (:data:`__version__`)."""
    return __version__
