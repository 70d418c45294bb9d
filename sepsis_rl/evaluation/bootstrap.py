"""Patient-level bootstrap intervals, vectorised: resamples are count matrices, not loops.

A resample draws N patients with replacement; it is represented by `counts[b, i]`, how many times
patient i was drawn, so any estimator written as `statistic(counts) -> [B]` (see estimators.py)
evaluates a whole block of resamples with a few matrix products. Patients, not steps, are
resampled, because the steps of one stay are not independent.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

Statistic = Callable[[np.ndarray], np.ndarray]  # counts [B, N] -> values [B]
LOWER_BOUND_QUANTILE = 0.05


@dataclass(frozen=True)
class BootstrapResult:
    """A point estimate with its percentile interval over the resamples."""

    estimate: float  # the statistic on the data as observed (every count 1)
    low: float  # lower end of the interval
    high: float  # upper end of the interval
    sd: float  # standard deviation over the resamples (the bootstrap standard error)
    n_resamples: int
    # the 5th percentile: a one-sided 95% high-confidence lower bound (the bootstrap form of
    # Thomas et al., 2015): with 95% confidence the value is at least this
    lower_bound: float = float("nan")

    def to_dict(self) -> dict[str, float | int]:
        return {
            "estimate": self.estimate,
            "low": self.low,
            "high": self.high,
            "sd": self.sd,
            "n_resamples": self.n_resamples,
            "lower_bound": self.lower_bound,
        }


def resample_counts(n_patients: int, n_resamples: int, rng: np.random.Generator) -> np.ndarray:
    """[B, N] float64: how often each patient is drawn in each of B resamples of size N."""
    drawn = rng.integers(0, n_patients, size=(n_resamples, n_patients))
    offsets = np.arange(n_resamples)[:, None] * n_patients
    counts = np.bincount((drawn + offsets).ravel(), minlength=n_resamples * n_patients)
    return counts.reshape(n_resamples, n_patients).astype(np.float64)


def bootstrap(
    statistic: Statistic,
    n_patients: int,
    n_resamples: int = 1000,
    seed: int = 0,
    level: float = 0.95,
    block: int = 100,
) -> BootstrapResult:
    """Point estimate and percentile interval of `statistic` over patient-level resamples.

    Resamples are drawn `block` at a time so memory stays at block x N counts for any N.
    """
    rng = np.random.default_rng(seed)
    estimate = float(statistic(np.ones((1, n_patients)))[0])
    values = np.concatenate(
        [
            statistic(resample_counts(n_patients, min(block, n_resamples - start), rng))
            for start in range(0, n_resamples, block)
        ]
    )
    tail = (1.0 - level) / 2.0
    low, high, lower_bound = np.quantile(values, [tail, 1.0 - tail, LOWER_BOUND_QUANTILE])
    return BootstrapResult(
        estimate, float(low), float(high), float(values.std(ddof=1)), n_resamples, float(lower_bound)
    )
