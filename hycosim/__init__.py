"""hycosim: hybrid-automaton and FMI co-simulation for control studies.

The install namespace. Its rooms are subpackages: :mod:`hycosim.automaton` (the engine),
:mod:`hycosim.components` (control, quadrotor, formation and FMI blocks),
:mod:`hycosim.fmus` (the FMUs we ship and their build) and :mod:`hycosim.studies` (scenarios,
the command line, the paper study). The engine's main names are importable from here::

    from hycosim import Diagram, Master, StateSpace

They are loaded on first use, so ``import hycosim`` (and the command line) stays light.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: Names re-exported from :mod:`hycosim.automaton`, loaded on first access.
_ENGINE = (
    "Affine", "AlgebraicLoopError", "BandLimitedWhiteNoise", "Block", "Connection", "Constant",
    "Demux", "Diagram", "Edge", "FMUError", "Gain", "HybridAutomaton", "HybridFamily",
    "HycosimError", "Jump", "Master", "Mode", "Mux", "NonlinearIOBlock", "ODEBlock",
    "ParameterError", "RateTransition", "Recorder", "Saturation", "Selector", "ShapeError",
    "SimulationError", "StateSpace", "Step", "Subsystem", "Sum", "Table", "Trace",
    "UnitDelay", "WiringError", "ZenoError", "ZeroOrderHold", "simulate",
)

__all__ = ["__version__", *_ENGINE]

if TYPE_CHECKING:  # the type checker sees the names the lazy lookup below hands out
    from .automaton import (  # noqa: F401
        Affine,
        AlgebraicLoopError,
        BandLimitedWhiteNoise,
        Block,
        Connection,
        Constant,
        Demux,
        Diagram,
        Edge,
        FMUError,
        Gain,
        HybridAutomaton,
        HybridFamily,
        HycosimError,
        Jump,
        Master,
        Mode,
        Mux,
        NonlinearIOBlock,
        ODEBlock,
        ParameterError,
        RateTransition,
        Recorder,
        Saturation,
        Selector,
        ShapeError,
        SimulationError,
        StateSpace,
        Step,
        Subsystem,
        Sum,
        Table,
        Trace,
        UnitDelay,
        WiringError,
        ZenoError,
        ZeroOrderHold,
        simulate,
    )


def __getattr__(name: str) -> Any:
    if name in _ENGINE:
        value = getattr(importlib.import_module(".automaton", __name__), name)
        globals()[name] = value  # once loaded, a plain attribute
        return value
    raise AttributeError(f"module 'hycosim' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_ENGINE))
