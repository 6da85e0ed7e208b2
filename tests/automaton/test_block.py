"""The block base class: ports and their validation."""

from __future__ import annotations

import pytest
from hycosim.automaton import (
    Block,
    ParameterError,
)


def test_block_port_validation():
    with pytest.raises(ParameterError, match=r"`inputs` port 'u' must have a positive int size "
                                             r"or a shape tuple of positive ints; got 0"):
        Block("b", {"u": 0})
    with pytest.raises(ParameterError, match=r"`outputs` port 'y' .* got \(4, 0\)"):
        Block("b", outputs={"y": (4, 0)})
    with pytest.raises(ParameterError, match=r"`name` must be a non-empty str without dots"):
        Block("a.b")
