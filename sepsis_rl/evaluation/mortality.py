"""Return -> mortality maps: an estimated policy value (WDR, ...) read as a mortality.

`bins`, Figure 6 (appendix D.3, after Raghu et al., 2017): the test stays' real discounted returns
are binned into 30 intervals over [-15, 15]; the real mortality of each bin gives a curve, and a
value is read off it by linear interpolation between the centres of the bins that hold patients.
Returns outside [-15, 15] (a hand-shaped reward can leave the range) are counted in the end bins.
With terminal-only rewards the returns sit in two clusters (+-15 gamma^(T-1), about +-12.5 to
+-15) that separate deaths from survivors, so every filled bin is 0% or 100% (`degenerate`) and
the curve is a straight line between the clusters: the estimate is the value rescaled.

`linear` (the default), least squares of death on the per-stay return, and `logistic`, a logistic
regression of death on the return (L2 penalty, finite under the separation above), are fitted to
the stays, so each has a patient-bootstrap interval: every resample refits the map and maps that
resample's value (`estimated_mortality` takes the resample counts). The linear map is calibrated
at the physician by construction (least squares passes through the mean return and the observed
mortality) and is exact for terminal rewards up to the spread of gamma^(T-1), since then a stay's
death is a linear function of its return; a logistic map read at a policy's mean return is biased
by the curvature (E[sigmoid(G)] != sigmoid(E[G])).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from sepsis_rl.evaluation.estimators import REWARD_BOUND

MortalityMap = Literal["linear", "logistic", "bins"]
MORTALITY_MAPS: tuple[str, ...] = ("linear", "logistic", "bins")
N_BINS = 30  # the paper's bins over [-15, 15]
LOGISTIC_L2 = 1.0  # penalty on the slope of the return in units of 15 (scikit-learn's C = 1)
LOGISTIC_ITERATIONS = 50  # Newton steps; the penalised problem is strictly convex


@dataclass(frozen=True)
class MortalityCurve:
    """Real mortality per bin of the discounted return."""

    bin_edges: np.ndarray  # [n_bins + 1]
    patients: np.ndarray  # [n_bins] stays per bin
    deaths: np.ndarray  # [n_bins] deaths per bin

    @property
    def bin_centres(self) -> np.ndarray:
        return (self.bin_edges[:-1] + self.bin_edges[1:]) / 2

    @property
    def mortality(self) -> np.ndarray:
        """[n_bins] deaths / patients, NaN for empty bins."""
        return np.divide(
            self.deaths, self.patients, out=np.full(len(self.patients), np.nan), where=self.patients > 0
        )

    def estimate(self, value: float) -> float:
        """Estimated mortality of a policy whose expected return is `value`: linear interpolation
        between the centres of non-empty bins, the end bins' mortality beyond them."""
        filled = self.patients > 0
        if not filled.any():
            raise ValueError("mortality curve has no patients")
        return float(np.interp(value, self.bin_centres[filled], self.mortality[filled]))

    @property
    def degenerate(self) -> bool:
        """Every filled bin holds only deaths or only survivors: the return separates the outcomes,
        so between the clusters the curve is a straight line and tells nothing beyond the value."""
        filled = self.mortality[self.patients > 0]
        return bool(np.all((filled == 0) | (filled == 1)))

    def to_dict(self) -> dict[str, list[float] | bool]:
        return {
            "bin_edges": self.bin_edges.tolist(),
            "patients": self.patients.tolist(),
            "deaths": self.deaths.tolist(),
            "mortality": [None if np.isnan(m) else float(m) for m in self.mortality],
            "degenerate": self.degenerate,
        }

    @classmethod
    def from_dict(cls, payload: dict) -> MortalityCurve:
        """The curve `to_dict` wrote (its derived fields are recomputed, not read)."""
        return cls(
            np.asarray(payload["bin_edges"], dtype=np.float64),
            np.asarray(payload["patients"], dtype=np.int64),
            np.asarray(payload["deaths"], dtype=np.int64),
        )


def fit_mortality_curve(
    discounted_returns: np.ndarray,
    died: np.ndarray,
    n_bins: int = N_BINS,
    low: float = -REWARD_BOUND,
    high: float = REWARD_BOUND,
) -> MortalityCurve:
    """Bin one discounted return per stay into `n_bins` equal intervals over [low, high]."""
    died = np.asarray(died, dtype=bool)
    edges, bins = _return_bins(discounted_returns, n_bins, low, high)
    patients = np.bincount(bins, minlength=n_bins)
    deaths = np.bincount(bins, weights=died.astype(np.float64), minlength=n_bins).astype(np.int64)
    return MortalityCurve(edges, patients, deaths)


def _return_bins(returns: np.ndarray, n_bins: int, low: float, high: float) -> tuple[np.ndarray, np.ndarray]:
    """(edges [n_bins + 1], the bin of each return [N]); returns beyond the range go to the end bins."""
    edges = np.linspace(low, high, n_bins + 1)
    bins = np.clip(
        np.searchsorted(edges, np.asarray(returns, dtype=np.float64), side="right") - 1, 0, n_bins - 1
    )
    return edges, bins


def _linear_fit(returns: np.ndarray, died: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Count-weighted least squares died ~ intercept + slope * return, one fit per resample: [B], [B]."""
    total = counts.sum(axis=1)
    mean_return, mean_died = counts @ returns / total, counts @ died / total
    variance = counts @ returns**2 / total - mean_return**2
    covariance = counts @ (returns * died) / total - mean_return * mean_died
    slope = np.divide(covariance, variance, out=np.zeros_like(variance), where=variance > 1e-12)
    return mean_died - slope * mean_return, slope


def _logistic_fit(returns: np.ndarray, died: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Count-weighted, L2-penalised logistic regression of died on return / 15, by Newton's method,
    one fit per resample: intercept [B] and slope per unit of return [B]."""
    design = np.column_stack([np.ones_like(returns), returns / 15.0])  # [N, 2]
    penalty = np.diag([0.0, LOGISTIC_L2])
    theta = np.zeros((len(counts), 2))
    for _ in range(LOGISTIC_ITERATIONS):
        probability = 1.0 / (1.0 + np.exp(-(theta @ design.T)))  # [B, N]
        gradient = (counts * (probability - died)) @ design + theta @ penalty
        curvature = counts * probability * (1.0 - probability)
        hessian = np.einsum("bn,ni,nj->bij", curvature, design, design) + penalty
        theta -= np.linalg.solve(hessian, gradient[:, :, None])[:, :, 0]
    return theta[:, 0], theta[:, 1] / 15.0


def estimated_mortality(
    mapping: MortalityMap,
    returns: np.ndarray,
    died: np.ndarray,
    values: np.ndarray,
    counts: np.ndarray | None = None,
) -> np.ndarray:
    """[B] mortality of policies with values [B], by the `mapping` fitted to the stays (`returns`,
    `died`, [N]) of each resample (`counts` [B, N]; None: the data as observed), clipped to [0, 1]."""
    returns, died = np.asarray(returns, np.float64), np.asarray(died, np.float64)
    counts = np.ones((1, len(returns))) if counts is None else counts
    values = np.broadcast_to(np.asarray(values, dtype=np.float64), (len(counts),))
    if mapping == "linear":
        intercept, slope = _linear_fit(returns, died, counts)
        return np.clip(intercept + slope * values, 0.0, 1.0)
    if mapping == "logistic":
        intercept, slope = _logistic_fit(returns, died, counts)
        return 1.0 / (1.0 + np.exp(-(intercept + slope * values)))
    if mapping != "bins":
        raise ValueError(f"mapping: unknown mortality map {mapping!r} (use {', '.join(MORTALITY_MAPS)})")
    edges, bins = _return_bins(returns, N_BINS, -REWARD_BOUND, REWARD_BOUND)
    membership = np.eye(N_BINS)[bins]  # [N, bins]
    curves = [
        MortalityCurve(edges, patients, deaths)
        for patients, deaths in zip(counts @ membership, counts @ (membership * died[:, None]))
    ]
    return np.array([curve.estimate(value) for curve, value in zip(curves, values)])
