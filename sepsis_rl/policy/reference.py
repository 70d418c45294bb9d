"""Hand-written reference policies to compare learned ones with (the simulator's own, `physician`,
`no-treatment`, `random` and `oracle`, are in `sepsis_rl.cohort.simulator.REFERENCE_POLICIES`)."""

from __future__ import annotations

import numpy as np

from sepsis_rl.actions import N_BINS, action_of
from sepsis_rl.features.transform import CohortTransform


class ObservationRule:
    """A hand-written Policy on the normalised states only: a large fluid bolus while MAP < 70,
    the balance under 4 L and PaO2/FiO2 over 150, a moderate vasopressor while MAP < 62. It shows
    that the physician can be beaten from what is observed, without the hidden state."""

    n_actions = N_BINS * N_BINS

    def __init__(self, transform: CohortTransform) -> None:
        def normalised(feature: str, value: float) -> float:
            index = transform.features.index(feature)
            assert transform.kinds[index] == "linear", feature
            return (value - transform.means[index]) / transform.stds[index]

        self.columns = [transform.features.index(f) for f in ("MeanBP", "cumulated_balance", "PaO2_FiO2")]
        self.fluid_below_map, self.vaso_below_map = normalised("MeanBP", 70.0), normalised("MeanBP", 62.0)
        self.balance_limit, self.pf_floor = (
            normalised("cumulated_balance", 4000.0),
            normalised("PaO2_FiO2", 150.0),
        )

    def q_values(self, states: np.ndarray) -> None:
        return None

    def action_probabilities(self, states: np.ndarray, temperature: float = 1.0) -> np.ndarray:
        return np.eye(self.n_actions)[self.greedy_action(states)]

    def greedy_action(self, states: np.ndarray) -> np.ndarray:
        mean_bp, balance, pf_ratio = (states[:, column] for column in self.columns)
        fill = (mean_bp < self.fluid_below_map) & (balance < self.balance_limit) & (pf_ratio > self.pf_floor)
        iv_bin = np.where(fill, 4, 1)
        vaso_bin = np.where(mean_bp < self.vaso_below_map, 2, 0)
        return action_of(iv_bin, vaso_bin).astype(np.int64)
