"""The command line's process set-up (``studies/cli.py``): OpenBLAS's idle threads told to
sleep soon, unless the environment says otherwise or numpy is already loaded."""

from __future__ import annotations

import sys

from hycosim.studies import cli

VAR = "OPENBLAS_THREAD_TIMEOUT"


def test_the_blas_thread_timeout_is_set_before_numpy_loads(monkeypatch):
    monkeypatch.delenv(VAR, raising=False)
    monkeypatch.delitem(sys.modules, "numpy")  # (as in a fresh `hycosim` process)
    cli._quiet_blas_threads()
    assert cli.BLAS_THREAD_TIMEOUT == "20"
    assert sys.modules.get("numpy") is None
    import os

    assert os.environ[VAR] == "20"


def test_a_timeout_the_user_set_is_kept(monkeypatch):
    monkeypatch.setenv(VAR, "26")
    monkeypatch.delitem(sys.modules, "numpy")
    cli._quiet_blas_threads()
    import os

    assert os.environ[VAR] == "26"


def test_nothing_is_set_once_numpy_is_loaded(monkeypatch):
    import os

    import numpy  # noqa: F401 - loaded: OpenBLAS has read its environment already

    monkeypatch.delenv(VAR, raising=False)
    cli._quiet_blas_threads()
    assert VAR not in os.environ
