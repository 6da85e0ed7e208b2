"""FMUs as blocks (generic: nothing quadrotor-specific): co-simulation FMUs
(:class:`FMUBlock`, FMI 3.0 with Event Mode and Clocks: :mod:`components.fmi.events`),
model-exchange FMUs integrated inside the block (:class:`FMUModelExchangeBlock`), FMI
2.0 and 3.0, and FMI 3.0 scheduled execution (:class:`FMUScheduledBlock`); how each
variable type appears is described in :mod:`components.fmi.variables`; SSP systems are
read and written by :func:`read_ssp` and :func:`write_ssp` (:mod:`components.fmi.ssp`),
libcosim's ``OspSystemStructure.xml`` read by :func:`read_osp` (:mod:`components.fmi.osp`).

The public names import from here (``from hycosim.components.fmi import FMUBlock``); they
are loaded on first use, so importing the package does not load fmpy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .block import FMUBlock, read_description
    from .me import FMUModelExchangeBlock
    from .osp import read_osp
    from .scheduled import FMUScheduledBlock
    from .ssp import read_ssp, write_ssp

__all__ = ["FMUBlock", "FMUModelExchangeBlock", "FMUScheduledBlock", "read_description",
           "read_osp", "read_ssp", "write_ssp"]

_WHERE = {"FMUBlock": "block", "read_description": "block", "FMUModelExchangeBlock": "me",
          "FMUScheduledBlock": "scheduled",
          "read_ssp": "ssp", "write_ssp": "ssp", "read_osp": "osp"}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
