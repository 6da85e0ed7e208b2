"""The quick study, run once per session for the end-to-end files that read it."""

from __future__ import annotations

import pytest

from tests.e2e.quick_study import quick_study


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return quick_study(str(tmp_path_factory.getbasetemp()))
