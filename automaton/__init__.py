"""hycosim's engine: blocks, diagrams, the co-simulation master, hybrid
automata and traces. It knows nothing about quadrotors."""

from .block import Block
from .blocks import (
                     Affine,
                     BandLimitedWhiteNoise,
                     Constant,
                     Demux,
                     Gain,
                     Mux,
                     NonlinearIOBlock,
                     ODEBlock,
                     RateTransition,
                     Recorder,
                     Saturation,
                     Selector,
                     StateSpace,
                     Step,
                     Sum,
                     Table,
                     UnitDelay,
                     ZeroOrderHold,
)
from .diagram import Connection, Diagram
from .exceptions import (
                     AlgebraicLoopError,
                     FMUError,
                     HycosimError,
                     ParameterError,
                     ShapeError,
                     SimulationError,
                     WiringError,
                     ZenoError,
)
from .family import HybridFamily, InfNormGuard
from .hybrid import Edge, HybridAutomaton, Mode
from .integrate import rk4, rk4_step
from .master import Master, simulate
from .subsystem import Subsystem
from .trace import Jump, Trace

__all__ = [
    "Affine", "BandLimitedWhiteNoise", "Block", "Constant", "Demux", "Gain", "Mux",
    "NonlinearIOBlock", "ODEBlock", "RateTransition", "Recorder", "Saturation", "Selector",
    "StateSpace", "Step", "Subsystem",
    "Sum", "Table", "UnitDelay", "ZeroOrderHold", "Connection", "Diagram", "AlgebraicLoopError",
    "FMUError", "HycosimError",
    "ParameterError", "ShapeError", "SimulationError", "WiringError", "ZenoError", "Edge",
    "HybridAutomaton", "HybridFamily", "InfNormGuard", "Mode", "rk4", "rk4_step", "Master",
    "simulate", "Jump",
    "Trace",
]
