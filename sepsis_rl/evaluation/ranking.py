"""How well an off-policy estimator ranks a set of policies whose true values are known (the
simulator's closed loop): the questions a model-selection study asks of it (SCOPE-RL's `ope/ops.py`
keeps the same metrics beside its estimators).

- `spearman`: do the estimates order the policies as their true values do?
- `regret_points`: how much worse, in true mortality, is the policy the estimator would deploy
  than the best one?
- `coverage`: how often does the estimator's interval hold the true value?
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats


def spearman(estimates: np.ndarray, truths: np.ndarray) -> float:
    """Spearman's rank correlation (average ranks for ties) over the pairs with a finite estimate."""
    finite = np.isfinite(estimates)
    if finite.sum() < 3:
        return float("nan")
    ranks = [pd.Series(values[finite]).rank() for values in (estimates, truths)]
    return float(ranks[0].corr(ranks[1]))


def spearman_interval(
    estimates: np.ndarray, truths: np.ndarray, n_resamples: int = 1000, seed: int = 0, level: float = 0.95
) -> tuple[float, float]:
    """Percentile interval of `spearman` over the zoo's policies resampled with replacement: how
    far a Spearman from a zoo this size could move had other, similar policies been drawn. NaN
    where fewer than 3 policies have a finite estimate."""
    finite = np.isfinite(estimates)
    estimates, truths = np.asarray(estimates)[finite], np.asarray(truths)[finite]
    if len(estimates) < 3:
        return float("nan"), float("nan")
    picks = np.random.default_rng(seed).integers(0, len(estimates), (n_resamples, len(estimates)))
    ranked = [stats.rankdata(values[picks], axis=1) for values in (estimates, truths)]
    centred = [ranks - ranks.mean(axis=1, keepdims=True) for ranks in ranked]
    spread = np.sqrt((centred[0] ** 2).sum(axis=1) * (centred[1] ** 2).sum(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):  # a resample of one repeated policy: no ranking
        correlations = (centred[0] * centred[1]).sum(axis=1) / spread
    tail = (1 - level) / 2 * 100
    low, high = np.nanpercentile(correlations, [tail, 100 - tail])
    return float(low), float(high)


def regret_points(estimates: np.ndarray, true_mortality: np.ndarray) -> float:
    """True mortality of the top-estimated policy minus the best true mortality of the zoo, in points
    (a policy without a finite estimate cannot be picked, but may be the best)."""
    if not np.isfinite(estimates).any():
        return float("nan")
    return float(100 * (true_mortality[np.nanargmax(estimates)] - true_mortality.min()))


def coverage(low: np.ndarray, high: np.ndarray, truths: np.ndarray) -> float:
    """Share of the policies with an interval whose interval holds the truth (high may be +inf)."""
    defined = ~np.isnan(low) & ~np.isnan(high)
    if not defined.any():
        return float("nan")
    return float(np.mean((low[defined] <= truths[defined]) & (truths[defined] <= high[defined])))
