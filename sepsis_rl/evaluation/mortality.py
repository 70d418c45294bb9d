"""The return -> mortality mapping of Figure 6 (appendix D.3, after Raghu et al., 2017).

The test stays' real discounted returns are binned into 30 intervals over [-15, 15]; the real
mortality of each bin gives a curve, and an estimated policy value (WDR) is read off it by linear
interpolation between the centres of the bins that hold patients. Returns outside [-15, 15] (a
hand-shaped reward can leave the range) are counted in the end bins, not dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
        return np.divide(self.deaths, self.patients, out=np.full(len(self.patients), np.nan),
                         where=self.patients > 0)

    def estimate(self, value: float) -> float:
        """Estimated mortality of a policy whose expected return is `value`: linear interpolation
        between the centres of non-empty bins, the end bins' mortality beyond them."""
        filled = self.patients > 0
        if not filled.any():
            raise ValueError("mortality curve has no patients")
        return float(np.interp(value, self.bin_centres[filled], self.mortality[filled]))

    def to_dict(self) -> dict[str, list[float]]:
        return {"bin_edges": self.bin_edges.tolist(), "patients": self.patients.tolist(),
                "deaths": self.deaths.tolist(),
                "mortality": [None if np.isnan(m) else float(m) for m in self.mortality]}


def fit_mortality_curve(
    discounted_returns: np.ndarray, died: np.ndarray, n_bins: int = 30, low: float = -15.0, high: float = 15.0
) -> MortalityCurve:
    """Bin one discounted return per stay into `n_bins` equal intervals over [low, high]."""
    discounted_returns = np.asarray(discounted_returns, dtype=np.float64)
    died = np.asarray(died, dtype=bool)
    edges = np.linspace(low, high, n_bins + 1)
    bins = np.clip(np.searchsorted(edges, discounted_returns, side="right") - 1, 0, n_bins - 1)
    patients = np.bincount(bins, minlength=n_bins)
    deaths = np.bincount(bins, weights=died.astype(np.float64), minlength=n_bins).astype(np.int64)
    return MortalityCurve(edges, patients, deaths)
