"""Statistics of the study: means with confidence intervals, and the report's paired
tests as one family under Holm's correction."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def _ci(x) -> dict:
    """Mean and the 95 % confidence interval of the mean (Student t, n - 1 dof)."""
    from scipy.stats import t

    x = np.asarray(x, dtype=float)
    mean = float(np.mean(x))
    half = float(t.ppf(0.975, len(x) - 1) * np.std(x, ddof=1) / np.sqrt(len(x))) \
        if len(x) > 1 else float("nan")
    return {"mean": mean, "low": mean - half, "high": mean + half, "n": int(len(x))}


def holm(pvalues: Sequence[float], alpha: float = 0.05) -> list[bool]:
    """Holm's step-down rejections of a family of tests at family-wise level ``alpha``:
    sorted ascending, p_(k) is rejected while p_(k) <= alpha / (m - k + 1)."""
    order = np.argsort(pvalues, kind="stable")
    m = len(pvalues)
    out = [False] * m
    for rank, i in enumerate(order):
        if pvalues[i] > alpha / (m - rank):
            break
        out[i] = True
    return out


def p_below_zero(d) -> float:
    """One-sided p-value of a paired t-test that the mean of the differences ``d`` is
    below 0 (H0: mean >= 0); NaN for fewer than two differences."""
    from scipy.stats import ttest_1samp

    d = np.asarray(d, dtype=float)
    if len(d) < 2:
        return math.nan
    if np.all(d == d[0]):  # no spread: the sign decides exactly
        return 0.0 if d[0] < 0 else 1.0
    return float(ttest_1samp(d, 0.0, alternative="less").pvalue)


class Family:
    """Every paired comparison a report makes, decided together: Holm's step-down over
    the family keeps the chance of any false "better" at ``alpha``.

    A report is evaluated twice: the first pass registers each comparison's p-value
    under its key (:meth:`better` answers uncorrected, and that answer is thrown away);
    :meth:`close` applies Holm's correction; the second pass, making the same
    comparisons, gets the corrected decisions. A comparison of deterministic runs (one
    difference) is exact: its sign decides, and it is not in the family.
    """

    def __init__(self, alpha: float = 0.05):
        self.alpha = alpha
        self.p: dict[str, float] = {}
        self.decided: dict[str, bool] | None = None

    def better(self, key: str, d) -> bool:
        """Whether the mean of the paired differences ``d`` (a - b) is below 0."""
        d = list(d)
        if len(d) == 1:
            return d[0] < 0
        if not d:
            return False
        if self.decided is not None:
            if key not in self.decided:
                raise KeyError(f"comparison {key!r} was not made in the first pass")
            return self.decided[key]
        self.p[key] = p_below_zero(d)
        return self.p[key] < self.alpha

    def close(self) -> None:
        """Decide the family (Holm); later :meth:`better` calls return the decisions."""
        keys = list(self.p)
        self.decided = dict(zip(keys, holm([self.p[k] for k in keys], self.alpha),
                                strict=True))

    @property
    def size(self) -> int:
        return len(self.p)
