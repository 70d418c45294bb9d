"""The physician (behaviour) policy pi_b by k-nearest neighbours in the normalised state space.

Appendix D.3: pi_b(a | s*) = N(a | s*) / k, the share of the k = 300 training states nearest to s*
whose logged action was a. A share of 0 would make the importance ratio pi_e / pi_b infinite for a
logged action that none of the neighbours took, so every probability is raised to at least
`probability_floor` (default 0.001, under the smallest non-zero share 1/300) and the row
renormalised: the floor bounds any single ratio pi_e / pi_b by about 1 / floor.

The neighbour search is scikit-learn's (brute force on these ~45 dimensions, where trees do not
help). The class implements the Policy protocol, so the physician can itself be evaluated.
"""

from __future__ import annotations

import os
from typing import Callable

import numpy as np
import pydantic
from sklearn.neighbors import NearestNeighbors
from threadpoolctl import threadpool_limits

from sepsis_rl.config import StrictConfig
from sepsis_rl.errors import UserInputError

N_ACTIONS = 25


class KNNBehaviourConfig(StrictConfig):
    n_neighbors: int = pydantic.Field(300, gt=0, description="k, the neighbours counted per state (paper: 300)")
    probability_floor: float = pydantic.Field(
        1e-3, gt=0, lt=1.0 / N_ACTIONS,
        description="pi_b(a|s) is raised to at least this, then renormalised; bounds each ratio near 1/floor",
    )
    query_block: int = pydantic.Field(5000, gt=0, description="states per neighbour query (bounds memory)")


class KNNBehaviourPolicy:
    """pi_b(a | s) from the actions of the k nearest training states; `fit` then `action_probabilities`."""

    n_actions = N_ACTIONS

    def __init__(self, config: KNNBehaviourConfig | None = None) -> None:
        self.config = config or KNNBehaviourConfig()

    def fit(self, states: np.ndarray, actions: np.ndarray) -> KNNBehaviourPolicy:
        """Index the training states (normalised, [N, D]) and their logged actions (0..24)."""
        actions = np.asarray(actions, dtype=np.int64)
        if len(states) < self.config.n_neighbors:
            raise UserInputError(f"n_neighbors: k = {self.config.n_neighbors} is more than the {len(states)} "
                                 "training states of the KNN physician policy")
        self.neighbours_ = NearestNeighbors(n_neighbors=self.config.n_neighbors, algorithm="brute")
        self.neighbours_.fit(np.asarray(states, dtype=np.float32))
        self.actions_ = actions
        return self

    def action_counts(self, states: np.ndarray, progress: Callable[..., None] | None = None) -> np.ndarray:
        """N(a | s): [N, 25] int64 counts of each action among the k nearest training states."""
        states = np.asarray(states, dtype=np.float32)
        blocks = []
        for start in range(0, len(states), self.config.query_block):
            block = states[start:start + self.config.query_block]
            # scikit-learn's neighbour search runs on OpenMP, which torch.set_num_threads(1) also caps
            with threadpool_limits(limits=os.cpu_count() or 1, user_api="openmp"):
                neighbours = self.neighbours_.kneighbors(block, return_distance=False)
            neighbour_actions = self.actions_[neighbours]
            # one bincount over (row, action) pairs counts every row of the block at once
            flat = np.arange(len(block))[:, None] * self.n_actions + neighbour_actions
            blocks.append(np.bincount(flat.ravel(), minlength=len(block) * self.n_actions).reshape(-1, self.n_actions))
            if progress is not None:
                progress(start + len(block), len(states))
        return np.concatenate(blocks) if blocks else np.zeros((0, self.n_actions), dtype=np.int64)

    def action_probabilities(
        self, states: np.ndarray, temperature: float = 1.0, progress: Callable[..., None] | None = None
    ) -> np.ndarray:
        """pi_b(. | s) as [N, 25]: max(N(a|s) / k, floor), renormalised. `temperature` is ignored
        (the physician has no Q-function to soften); it is accepted for the Policy protocol."""
        shares = self.action_counts(states, progress) / self.config.n_neighbors
        floored = np.maximum(shares, self.config.probability_floor)
        return floored / floored.sum(axis=1, keepdims=True)

    def q_values(self, states: np.ndarray) -> None:
        return None

    def greedy_action(self, states: np.ndarray) -> np.ndarray:
        """The most frequent action among the neighbours (ties: the lowest action index)."""
        return self.action_counts(states).argmax(axis=1)
