"""The quick study the end-to-end files read, run once per test session."""

from __future__ import annotations

import functools
from pathlib import Path

#: The quick study's --set: the circle half a metre higher (every metric is relative to the
#: reference, so the claims do not move; the traces and the record show it).
SETS = {"reference.altitude": 2.5}


@functools.lru_cache(maxsize=1)
def quick_study(root: str):
    """The study with --quick over 8 s (3 s of noise) and :data:`SETS`, run once per test
    session."""
    from hycosim.studies.paper.study import run_study

    out = Path(root) / "quick-study"
    return out, run_study(out, duration=8.0, quick=True, sets=SETS,
                          argv=["study", "paper", "--quick", "--set", "reference.altitude=2.5"])
