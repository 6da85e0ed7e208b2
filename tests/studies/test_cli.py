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
    assert sys.modules.get("numpy") is None
    import os

    assert os.environ[VAR] == cli.BLAS_THREAD_TIMEOUT


def test_the_console_script_loads_no_numpy_before_main():
    # what the `hycosim` script imports before it calls main(): numpy not among it, else
    # OpenBLAS would have read its environment before the timeout is set
    import subprocess

    code = "import sys, hycosim.studies.cli; print('numpy' in sys.modules)"
    got = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert got.stdout.strip() == "False", got.stderr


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
