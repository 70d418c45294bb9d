"""Patient-level bootstrap intervals, vectorised: resamples are count matrices, not loops.

A resample draws N patients with replacement; it is represented by `counts[b, i]`, how many times
patient i was drawn, so any estimator written as `statistic(counts) -> [B]` (see estimators.py)
evaluates a whole block of resamples with a few matrix products. Patients, not steps, are
resampled, because the steps of one stay are not independent. An estimate that reads a fitted
Q-model also has the model's error, which resampling the test stays does not see:
`with_model_error` adds it from refits of the model on resampled training stays.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
from scipy import stats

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


def with_model_error(
    result: BootstrapResult, refit_values: np.ndarray, level: float = 0.95
) -> BootstrapResult:
    """`result`, the test-stay bootstrap of an estimate that reads a fitted Q-model, widened by the
    model's error: `refit_values` [R] is the same estimate with the model refitted R times on
    bootstrap resamples of the training stays (each with its own initialisation).

    Why this is sound: the estimate is a function of two independent samples, the training stays
    (through Q-hat) and the test stays (through the mean over them). By the law of total variance
    its variance is E[Var(estimate | Q-hat)] + Var(E[estimate | Q-hat]): the test-stay bootstrap
    estimates the first, the spread over refits the second (the bootstrap of FQE over episodes is
    consistent: Hao et al., 2021, "Bootstrapping fitted Q-evaluation for off-policy inference").
    Independent errors add in variance, so each end of the interval lies at the test bootstrap's
    half-width and the model's added in quadrature; the model's half-width is the refits' standard
    deviation times Student's t with R - 1 degrees of freedom, as R is a handful of fits. The
    estimate stays the fit on all training stays. Neither resampling sees the bias of the function
    class (Q-hat extrapolated to actions the data lacks). Fewer than 2 refits: `result` unchanged."""
    refit_values = np.asarray(refit_values, dtype=np.float64)
    if len(refit_values) < 2:
        return result
    model_sd = float(refit_values.std(ddof=1))
    dof = len(refit_values) - 1
    two_sided, one_sided = stats.t.ppf([1 - (1 - level) / 2, 1 - LOWER_BOUND_QUANTILE], dof) * model_sd

    def widened(distance: float, half_width: float) -> float:
        """The test bootstrap's distance from the estimate to one end (0 where the estimate lies past
        that end) combined in quadrature with the model's half-width."""
        return float(np.hypot(max(distance, 0.0), half_width))

    estimate = result.estimate
    return replace(
        result,
        low=estimate - widened(estimate - result.low, two_sided),
        high=estimate + widened(result.high - estimate, two_sided),
        sd=float(np.hypot(result.sd, model_sd)),
        lower_bound=estimate - widened(estimate - result.lower_bound, one_sided),
    )
