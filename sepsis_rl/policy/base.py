"""The policy API every later stage uses (evaluation, the simulator's closed loop, recommend).

All methods take normalised states (the `s_*` columns of the trajectory table, in the order of the
fitted transform's state columns) as a float array of shape [N, D].
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Policy(Protocol):
    """A fitted treatment policy over the 25 discrete actions (5 * iv_bin + vaso_bin)."""

    n_actions: int

    def q_values(self, states: np.ndarray) -> np.ndarray | None:
        """Q(s, .) as [N, n_actions], or None for policies without a Q-function (bc)."""

    def action_probabilities(self, states: np.ndarray, temperature: float = 1.0) -> np.ndarray:
        """pi(. | s) as [N, n_actions]: softmax(Q / temperature), or the policy's own probabilities."""

    def greedy_action(self, states: np.ndarray) -> np.ndarray:
        """argmax action per state, int64 [N]."""
