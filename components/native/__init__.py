"""What the components' compiled kernels share, and nothing else: the C header of
numpy's scalar semantics they include (:data:`MATH_H`).

Each accelerated kernel lives beside its block (D20): its C source next to the
block's module (``components/quadrotor/mixer.c`` beside ``mixer.py``), its
:class:`~hycosim.automaton.native.Signature`, :class:`~hycosim.automaton.native.Library`
and compiled twin in the module of its numpy reference, registered there
(:func:`hycosim.automaton.native.register`); the generic build, binding and
registry are :mod:`hycosim.automaton.native`. This room imports no block.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["MATH_H"]

#: ``kernel_math.h`` (numpy's ``maximum``, ``minimum`` and float ``%``, NaN as numpy has
#: it): a header of each components' :class:`~hycosim.automaton.native.Library` (its
#: text is part of the build's hash; its folder goes on the include path).
MATH_H = Path(__file__).resolve().parent / "kernel_math.h"
