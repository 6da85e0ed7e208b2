"""Small validators that turn bad input into a :class:`ParameterError` whose
message names the parameter, the allowed range or shape, and the value got."""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from .exceptions import ParameterError, ShapeError

__all__ = ["positive_int", "positive_float", "nonnegative_float", "in_range", "as_array",
           "check_keywords"]


def positive_int(name: str, value: Any) -> int:
    """Return ``value`` as an int, or raise if it is not a positive integer."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ParameterError(f"`{name}` must be a positive int; got {value!r}.")
    return int(value)


def positive_float(name: str, value: Any) -> float:
    """Return ``value`` as a float, or raise if it is not finite and > 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"`{name}` must be a positive number; got {value!r}.") from None
    if not math.isfinite(v) or v <= 0.0:
        raise ParameterError(f"`{name}` must be a positive number; got {value!r}.")
    return v


def nonnegative_float(name: str, value: Any) -> float:
    """Return ``value`` as a float, or raise if it is not finite and >= 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"`{name}` must be a number >= 0; got {value!r}.") from None
    if not math.isfinite(v) or v < 0.0:
        raise ParameterError(f"`{name}` must be a number >= 0; got {value!r}.")
    return v


def in_range(name: str, value: Any, lo: float, hi: float) -> float:
    """Return ``value`` as a float, or raise if it is outside ``[lo, hi]``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"`{name}` must be a number in [{lo}, {hi}]; got {value!r}.") from None
    if not (lo <= v <= hi):
        raise ParameterError(f"`{name}` must be in [{lo}, {hi}]; got {value!r}.")
    return v


def as_array(name: str, value: Any, shape: Sequence[int | None] | None = None,
             finite: bool = True) -> np.ndarray:
    """Return ``value`` as a float array of the given shape (None = any length).

    Raises
    ------
    ShapeError
        If the shape differs; the message says expected and found.
    ParameterError
        If ``finite`` and the array holds NaN or inf.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"`{name}` must be a numeric array; got {value!r}.") from None
    if shape is not None:
        ok = arr.ndim == len(shape) and all(s is None or s == a
                                            for s, a in zip(shape, arr.shape, strict=True))
        if not ok:
            want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + \
                   ("," if len(shape) == 1 else "") + ")"
            raise ShapeError(f"`{name}` must have shape {want}; got shape {arr.shape}.")
    if finite and not np.all(np.isfinite(arr)):
        raise ParameterError(f"`{name}` must be finite; got {arr!r}.")
    return arr


def check_keywords(owner: str, given: dict, allowed: Sequence[str]) -> None:
    """Raise a ParameterError naming the first unknown keyword of ``given``."""
    from .exceptions import did_you_mean

    for key in given:
        if key not in allowed:
            raise ParameterError(f"{owner}: unknown keyword `{key}`{did_you_mean(key, allowed)}; "
                                 f"allowed: {', '.join(sorted(allowed))}.")
