"""Tuning groups: a fleet's instances in contiguous groups, each served by its own design.

A study that compares many tunings of one controller runs them as one fleet: group
``g`` holds instances ``starts[g] .. starts[g] + sizes[g] - 1`` and is served by design
``g`` (an MPC, a tube, a gain). A controller block built with ``groups`` keeps one
per-instance state for all of them; its numpy path runs each group's design on the
group's rows (exactly what a block of that design alone would do on them), its
compiled path reads the designs stacked (:func:`components.control.compiled.stack`) in
one call.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from hycosim.automaton.exceptions import ParameterError, ShapeError

__all__ = ["TuningGroups", "designs_of"]

Index = slice | np.ndarray
_ALL = slice(None)


class TuningGroups:
    """Contiguous groups of ``instances`` (their sizes, in order).

    Parameters
    ----------
    sizes : sequence of int
        The instances of each group (each >= 1), summing to ``instances``.
    instances : int
        N, the fleet's instances.
    """

    def __init__(self, sizes: Sequence[int], instances: int):
        try:
            sizes = [int(s) for s in sizes]
        except (TypeError, ValueError):
            raise ParameterError(f"`groups` must be a sequence of group sizes (ints >= 1); "
                                 f"got {sizes!r}.") from None
        if not sizes or min(sizes) < 1:
            raise ParameterError(f"`groups` must hold one size >= 1 per design; got {sizes}.")
        if sum(sizes) != instances:
            raise ShapeError(f"`groups` must sum to the instances, {instances}; got {sizes} "
                             f"(sum {sum(sizes)}).")
        self.sizes = sizes
        self.N = instances
        self.starts = np.cumsum([0, *sizes])[:-1].tolist()
        self.slices = [slice(a, a + s) for a, s in zip(self.starts, sizes, strict=True)]
        #: the group of each instance (int64, as the kernels read it)
        self.index = np.repeat(np.arange(len(sizes), dtype=np.int64), sizes)

    def __len__(self) -> int:
        return len(self.sizes)

    def split(self, idx: Index) -> list[tuple[int, Any, Any]]:
        """``(group, positions, instances)`` of each group that ``idx`` (a slice of all
        instances, or an index array) meets: ``positions`` index ``idx``'s own order (the
        rows of a result for ``idx``), ``instances`` the group's instances among them, in
        that order."""
        if isinstance(idx, slice):
            if idx != _ALL:
                idx = np.arange(self.N)[idx]
            else:
                return [(g, s, s) for g, s in enumerate(self.slices)]
        idx = np.asarray(idx)
        of = self.index[idx]
        out: list[tuple[int, Any, Any]] = []
        for g in np.unique(of).tolist():
            pos = np.flatnonzero(of == g)
            out.append((g, pos, idx[pos]))
        return out  # type: ignore[return-value]


def designs_of(design, cls: type, name: str, groups, instances: int | None
               ) -> tuple[list, TuningGroups | None]:
    """The designs of a block (one ``design``, or one per group with ``groups``) and its
    :class:`TuningGroups`; ``ParameterError`` unless each is a ``cls``. A design given
    for two groups is copied (``design.copy()``) for the second."""
    many = not isinstance(design, cls)
    designs = list(design) if many else [design]
    if not designs or not all(isinstance(d, cls) for d in designs):
        got = type(design).__name__ if not many else \
            [type(d).__name__ for d in designs] or "an empty sequence"
        raise ParameterError(f"`{name}` must be a {cls.__name__} or one per tuning group; "
                             f"got {got}.")
    if groups is None:
        if len(designs) > 1:
            raise ParameterError(f"`{name}`: {len(designs)} designs need `groups` (the "
                                 f"instances of each); got none.")
        return designs, None
    if instances is None:
        raise ParameterError("`groups` needs a fleet block (`instances`); got instances=None.")
    tg = TuningGroups(groups, instances)
    if len(tg) != len(designs):
        raise ShapeError(f"`groups` must give the instances of each of the {len(designs)} "
                         f"designs; got {len(tg)} sizes.")
    # a design met twice (two groups of the same settings): its own solver state each,
    # so one group's QPs never warm-start from the other's
    seen: set[int] = set()
    for g, d in enumerate(designs):
        if id(d) in seen:
            designs[g] = d.copy()
        seen.add(id(d))
    return designs, tg
