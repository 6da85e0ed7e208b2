"""Statistics of the study: means with confidence intervals."""

from __future__ import annotations

import numpy as np


def _ci(x) -> dict:
    """Mean and the 95 % confidence interval of the mean (Student t, n - 1 dof)."""
    from scipy.stats import t

    x = np.asarray(x, dtype=float)
    mean = float(np.mean(x))
    half = float(t.ppf(0.975, len(x) - 1) * np.std(x, ddof=1) / np.sqrt(len(x))) \
        if len(x) > 1 else float("nan")
    return {"mean": mean, "low": mean - half, "high": mean + half, "n": int(len(x))}
