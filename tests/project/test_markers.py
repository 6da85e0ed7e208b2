"""The markers set by path (tests/conftest.py): under ``-m`` a file whose own markers leave
none of its tests selectable is not imported, and only such a file; its tests may carry
more markers (decorators, ``SLOW_TESTS``), so every value of the other names counts."""

from __future__ import annotations

import pytest

from tests.conftest import _file_markers, _may_select


@pytest.mark.parametrize("expr, fixed, may", [
    ("not slow", {"slow"}, False),
    ("not slow", {"slow", "e2e"}, False),
    ("not slow", {"needs_cc"}, True),
    ("not slow", set(), True),
    ("slow", set(), True),                      # a single slow test of a fast file (SLOW_TESTS)
    ("slow", {"needs_cc"}, True),
    ("needs_cc and not slow", {"slow", "needs_cc"}, False),
    ("e2e or not needs_cc", {"slow", "needs_cc"}, True),  # a test may also be e2e
    ("not e2e", {"slow", "e2e"}, False),
    ("parametrize and not slow", {"slow"}, False),
    ("parametrize", {"slow"}, True),            # a decorator's marker: may be there
    ("not slow(reason='x')", {"slow"}, True),   # the file's slow has no such keyword
    ("not (", {"slow"}, True),                  # a bad expression: collect, pytest reports it
])
def test_may_select(expr, fixed, may):
    assert _may_select(expr, fixed) is may


def test_file_markers_by_folder_and_path():
    assert _file_markers("e2e/test_cli") == {"slow", "e2e"}
    assert _file_markers("hostile/test_run") == {"slow", "needs_cc"}
    assert _file_markers("components/fmi/test_ports") == {"needs_cc"}
    assert _file_markers("studies/test_controller_fmu") == {"slow", "needs_cc"}
    assert _file_markers("automaton/test_blocks_python_control") == set()
