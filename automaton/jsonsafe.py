"""JSON of data that holds numpy values: hycosim's one sanitiser.

:func:`json_default` is ``json.dumps``'s ``default`` hook (numpy arrays and scalars as
plain lists and numbers); :func:`finite` makes a whole structure plain and turns every
non-finite number into ``None``, so the text is strict JSON (no ``NaN``, ``Infinity``).
The trace's formats, a run's ``summary.json`` and the study's and the stability report's
files all go through these two.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["finite", "json_default"]


def json_default(x: Any) -> Any:
    """``json.dumps(..., default=json_default)``: a numpy array as a list, a numpy scalar
    as its Python number; anything else is not JSON (TypeError, as json expects)."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def finite(x: Any) -> Any:
    """``x`` with numpy values made plain (dicts, lists and tuples walked) and every
    non-finite number replaced by None."""
    if isinstance(x, dict):
        return {k: finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite(v) for v in x]
    if isinstance(x, np.ndarray):
        return finite(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
