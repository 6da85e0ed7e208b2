"""The hostile suites' test FMU, built once per module that asks for it."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def crasher(tmp_path_factory) -> Path:
    """The quadrotor FMU that crashes past ``crash_time`` as ``crash_mode`` says."""
    from hycosim.fmus.build import build_model

    return build_model("crasher", 2, tmp_path_factory.mktemp("fmu"))
