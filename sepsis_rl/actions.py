"""The action space of the design: 5 IV-fluid bins x 5 vasopressor bins = 25 discrete actions.

Bin 0 of each drug is none given, bins 1-4 the quartiles of the non-zero doses of the training
split (`features/transform.py` fits them); action = 5 * iv_bin + vaso_bin. `IV_FLUID` and
`VASOPRESSOR` say how each drug's dose is shown to a clinician (unit, charted precision, bin ranges).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_BINS = 5  # dose bins per drug
N_ACTIONS = N_BINS * N_BINS


def action_of(iv_bin: np.ndarray, vaso_bin: np.ndarray) -> np.ndarray:
    """The action index of each (iv_bin, vaso_bin) pair."""
    return N_BINS * np.asarray(iv_bin) + np.asarray(vaso_bin)


def bins_of(action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(iv_bin, vaso_bin) of each action index."""
    action = np.asarray(action)
    return action // N_BINS, action % N_BINS


def sample_actions(probabilities: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
    """One action per row of `probabilities` [N, n_actions] (>= 0, not all 0; rescaled to sum to 1)
    by inverse CDF from `uniforms` [N] in [0, 1): the first action whose cumulative probability
    reaches its uniform."""
    cumulative = np.cumsum(np.asarray(probabilities, dtype=np.float64), axis=1)
    cumulative /= cumulative[:, -1:]
    n_actions = cumulative.shape[1]
    return np.minimum((cumulative < np.asarray(uniforms)[:, None]).sum(axis=1), n_actions - 1).astype(
        np.int64
    )


@dataclass(frozen=True)
class Dose:
    """How one drug's dose is shown to a clinician: its unit and the precision it is charted at."""

    name: str
    unit: str
    decimals: int
    column: str  # the dose's name in a table, with its unit

    def rounded(self, doses: np.ndarray) -> np.ndarray:
        return np.round(np.asarray(doses, dtype=np.float64), self.decimals)

    def bin_ranges(self, edges: np.ndarray) -> list[str]:
        """The dose range of each bin (`dose_bins`: none, then (0, q25], (q25, q50], (q50, q75], > q75)."""
        q25, q50, q75 = (f"{edge:.{self.decimals}f}" for edge in edges)
        return ["none", f"≤{q25}", f"{q25}-{q50}", f"{q50}-{q75}", f">{q75}"]


IV_FLUID = Dose("IV fluid", "mL per 4 h", 0, "iv_fluid_ml_per_4h")  # whole millilitres
VASOPRESSOR = Dose("vasopressor", "mcg/kg/min", 2, "vasopressor_mcg_kg_min")  # a pump's step: 0.01
