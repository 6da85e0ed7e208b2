"""The quadrotor's C model (``model.c``, ``model.h``: eqs. (12)-(17) and the RK4
sub-steps), one source for two builds: the fleet plant's compiled kernel
(:data:`components.quadrotor.plant.LIBRARY`) and the quadrotor FMU (:mod:`fmus.build`, which
takes it from here)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["SOURCE_DIR"]

#: The folder holding ``model.c`` and ``model.h``.
SOURCE_DIR = Path(__file__).resolve().parent
