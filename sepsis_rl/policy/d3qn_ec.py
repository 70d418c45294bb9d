"""D3QN-EC: d3qn plus an episodic-control memory of Monte-Carlo returns (Liang et al. 2023).

    loss = d3qn loss + mu * mean_i (Q(s_i, a_i) - H(s_i, a_i))^2        mu = 0.1 (Table 5: 0.3)

The memory H is built once from the training trajectories, with the reward column being trained
on; it is static (offline data), so it is looked up per transition index at no cost per step; the
term is not importance-weighted (a regression to a fixed target, not a TD error) and does not
change the priorities. With mu = 0 the update is exactly d3qn's.

mu: H is the physicians' partial return, not Q; as a regulariser it should not outweigh the TD
loss it regularises (whose importance weights are at most 1), so the default is 0.1, below Table 5's
0.3; reports/policy_quality.md (the mu rows) measures both and 0.

Two memories (`memory`):

- `cluster` (default): the paper's public code (Sepsisrl/Ours.py, `future_info_search`) clusters
  the states (k-means, 750 clusters) and, for a sampled (s, a), takes the 4-step discounted return
  r_t + gamma r_{t+1} + gamma^2 r_{t+2} + gamma^3 r_{t+3} of the first training row it finds with
  the same cluster and action. We follow the clusters, the matching and the 4 steps, and deviate
  in one place: H is the *mean* n-step return over every training row with the same (cluster,
  action), an estimate of E[G^(4) | c, a] instead of one arbitrary row, and a sum that meets the
  end of the stay stops there (the code gives such rows 0). `memory_steps = 0` uses the whole
  return instead (a Monte-Carlo estimate of the physicians' Q^{pi_b}(c, a)); reports/policy_quality.md
  measures it against 4 steps.
- `knn-max`: after model-free episodic control (Blundell et al. 2016), H(s, a) = the best full
  discounted return G_t among the k nearest keys (a Gaussian random projection of the state to
  `key_dim` dimensions, Johnson-Lindenstrauss) of the transitions that took a. The best return
  seen from similar (state, action) pairs is optimistic in a stochastic world: a lucky survivor
  pulls Q up for everyone near it. Kept for comparison.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import pydantic
import torch
from sklearn.neighbors import NearestNeighbors

from sepsis_rl.data.views import Transitions
from sepsis_rl.policy.d3qn import D3QN, D3QNConfig
from sepsis_rl.policy.support import Clustering, fit_clusters


class D3QNECConfig(D3QNConfig):
    mu: float = pydantic.Field(0.1, ge=0, description="weight of the episodic-memory term (Table 5: 0.3)")
    memory: Literal["cluster", "knn-max"] = pydantic.Field(
        "cluster",
        description="cluster: mean n-step return of the same (k-means state, action), as the paper's code; "
        "knn-max: best return of the k nearest keys",
    )
    n_clusters: int = pydantic.Field(
        750, gt=1, description="cluster memory: k-means clusters (the paper's code: 750)"
    )
    memory_steps: int = pydantic.Field(
        4,
        ge=0,
        description="cluster memory: steps of the n-step return (the paper's code: 4); 0: the whole return",
    )
    key_dim: int = pydantic.Field(
        8, gt=0, description="knn-max memory: dimensions of the random-projection key"
    )
    n_neighbors: int = pydantic.Field(
        5, gt=0, description="knn-max memory: k nearest keys whose best return is H"
    )
    memory_seed: int = pydantic.Field(0, ge=0, description="seed of the k-means or of the random projection")


def n_step_returns(transitions: Transitions, gamma: float, n_steps: int) -> np.ndarray:
    """sum_{k < n} gamma^k r_{t+k}, cut at the end of the stay (float64 [N]); n = 0: the whole return."""
    if n_steps == 0:
        return transitions.discounted_returns(gamma)
    returns = np.zeros(len(transitions), dtype=np.float64)
    alive = np.ones(len(transitions), dtype=bool)  # row t + k is still in t's stay
    rows = np.arange(len(transitions))
    for k in range(n_steps):
        ahead = np.minimum(rows + k, len(transitions) - 1)
        returns += np.where(alive, gamma**k * transitions.rewards[ahead], 0.0)
        alive &= transitions.dones[ahead] == 0
    return returns


def cluster_memory_values(
    transitions: Transitions,
    gamma: float,
    n_clusters: int,
    n_steps: int,
    seed: int,
    n_actions: int,
    clustering: Clustering = fit_clusters,
) -> np.ndarray:
    """H(s_i, a_i): the mean n-step return of the training rows with i's k-means cluster and action."""
    _, clusters = clustering(transitions.states, n_clusters, seed)
    pair = clusters * n_actions + transitions.actions
    returns = n_step_returns(transitions, gamma, n_steps)
    counts = np.bincount(pair)
    means = np.bincount(pair, weights=returns) / np.maximum(counts, 1)
    return means[pair].astype(np.float32)


def episodic_memory_values(
    transitions: Transitions,
    gamma: float,
    key_dim: int,
    n_neighbors: int,
    projection_seed: int,
    n_actions: int,
) -> np.ndarray:
    """knn-max: H(s_i, a_i) for every training transition i, the best return among its k nearest keys."""
    returns = transitions.discounted_returns(gamma)
    projection = np.random.default_rng(projection_seed).normal(
        0.0, 1.0 / np.sqrt(key_dim), (transitions.state_dim, key_dim)
    )
    keys = transitions.states.astype(np.float64) @ projection
    memory = np.empty(len(transitions), dtype=np.float32)
    for action in range(n_actions):
        rows = np.flatnonzero(transitions.actions == action)
        if len(rows) == 0:
            continue
        k = min(n_neighbors, len(rows))
        neighbours = (
            NearestNeighbors(n_neighbors=k).fit(keys[rows]).kneighbors(keys[rows], return_distance=False)
        )
        memory[rows] = returns[rows][neighbours].max(axis=1)
    return memory


class D3QNEC(D3QN):
    algo = "d3qn-ec"
    config_class = D3QNECConfig

    def __init__(
        self,
        config: D3QNECConfig | None = None,
        seeds: list[int] | tuple[int, ...] = (0,),
        device: str | torch.device = "cpu",
        clustering: Clustering = fit_clusters,
    ):
        """`clustering`: the k-means of the cluster memory (support.py's Clustering)."""
        super().__init__(config, seeds, device)
        self.clustering = clustering

    def _start(self, transitions: Transitions) -> None:
        super()._start(transitions)
        config = self.config
        if config.memory == "cluster":
            memory = cluster_memory_values(
                transitions,
                config.gamma,
                config.n_clusters,
                config.memory_steps,
                config.memory_seed,
                self.n_actions,
                self.clustering,
            )
        else:
            memory = episodic_memory_values(
                transitions,
                config.gamma,
                config.key_dim,
                config.n_neighbors,
                config.memory_seed,
                self.n_actions,
            )
        self.memory_ = torch.from_numpy(memory).to(self.device)

    def _extra_loss(self, q, q_taken, states, actions, index):
        return self.config.mu * (q_taken - self.memory_[index]).pow(2).mean(dim=1)
