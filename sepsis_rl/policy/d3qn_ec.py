"""D3QN-EC: d3qn plus an episodic-control memory of Monte-Carlo returns (Liang et al. 2023).

    loss = d3qn loss + mu * mean_i (Q(s_i, a_i) - H(s_i, a_i))^2        mu = 0.3 (Table 5)

The original has no public code; the choices made here, after model-free episodic control
(Blundell et al. 2016):
- Returns: H is built from the training trajectories once, before training, with the reward column
  being trained on: G_t = sum_k gamma^k r_{t+k} to the end of the stay (same gamma as the TD target).
- Keys: a fixed Gaussian random projection of the normalised state to `key_dim` dimensions
  (entries N(0, 1/key_dim); distances are preserved in expectation, Johnson-Lindenstrauss), drawn
  from `projection_seed`, so the memory is a property of the data, shared by every seed.
- Per action: each action has its own memory of the keys of the transitions that took it.
- Value: H(s, a) = max of G over the k nearest keys of the memory of a (exact k-NN, Euclidean,
  the transition itself included), the best return seen from a similar (state, action): an
  optimistic but observed target that speeds the propagation of the delayed terminal reward.
- The memory is static (offline data), so H is looked up per transition index at no cost per step;
  the term is not importance-weighted (it is a regression to a fixed target, not a TD error) and
  does not change the priorities.
With mu = 0 the update is exactly d3qn's (tests/policy/test_d3qn_ec.py checks bit-equality).
"""

from __future__ import annotations

import numpy as np
import pydantic
import torch
from sklearn.neighbors import NearestNeighbors

from sepsis_rl.policy.d3qn import D3QN, D3QNConfig
from sepsis_rl.policy.replay import Transitions


class D3QNECConfig(D3QNConfig):
    mu: float = pydantic.Field(0.3, ge=0, description="weight of the episodic-memory term (Table 5)")
    key_dim: int = pydantic.Field(8, gt=0, description="dimensions of the random-projection key (8: k-d trees stay fast)")
    n_neighbours: int = pydantic.Field(5, gt=0, description="k nearest keys whose best return is H(s, a)")
    projection_seed: int = pydantic.Field(0, ge=0, description="seed of the random projection")


def episodic_memory_values(transitions: Transitions, gamma: float, key_dim: int, n_neighbours: int,
                           projection_seed: int, n_actions: int) -> np.ndarray:
    """H(s_i, a_i) for every training transition i: the best return among its k nearest keys."""
    returns = transitions.discounted_returns(gamma)
    projection = np.random.default_rng(projection_seed).normal(0.0, 1.0 / np.sqrt(key_dim),
                                                               (transitions.state_dim, key_dim))
    keys = transitions.states.astype(np.float64) @ projection
    memory = np.empty(len(transitions), dtype=np.float32)
    for action in range(n_actions):
        rows = np.flatnonzero(transitions.actions == action)
        if len(rows) == 0:
            continue
        k = min(n_neighbours, len(rows))
        neighbours = NearestNeighbors(n_neighbors=k).fit(keys[rows]).kneighbors(keys[rows], return_distance=False)
        memory[rows] = returns[rows][neighbours].max(axis=1)
    return memory


class D3QNEC(D3QN):
    algo = "d3qn-ec"
    config_class = D3QNECConfig

    def _start(self, transitions: Transitions) -> None:
        super()._start(transitions)
        config = self.config
        memory = episodic_memory_values(transitions, config.gamma, config.key_dim, config.n_neighbours,
                                        config.projection_seed, self.n_actions)
        self.memory_ = torch.from_numpy(memory).to(self.device)

    def _extra_loss(self, q, q_taken, states, actions, index):
        return self.config.mu * (q_taken - self.memory_[index]).pow(2).mean(dim=1)
