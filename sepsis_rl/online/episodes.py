"""The online loops' episode store: whole episodes stored contiguously, so that the reward of every
stored transition can be rewritten from its own trajectory (credit assignment, refreshed as the
reward model changes) and the store doubles as Algorithm 1's trajectory space D. SAC (PointMaze)
samples its transitions from it; PPO (MiniGrid) only reads the rewards back.

Continuous ([A] float) or discrete (int index) actions and uniform sampling; the prioritised buffer
of the offline policies is sepsis_rl/policy/replay.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sepsis_rl.reward.batch import TrajectoryBatch


class EpisodeReplay:
    """Transitions (s, a, r, s', terminal) of whole episodes, oldest episodes dropped when full.
    `action_dim` None stores discrete actions (int64 indices)."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int | None):
        self.capacity = capacity
        self.observations = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.actions = (
            np.zeros(capacity, dtype=np.int64)
            if action_dim is None
            else np.zeros((capacity, action_dim), dtype=np.float32)
        )
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.next_observations = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.terminals = np.zeros(capacity, dtype=np.float32)
        self.size = 0
        self.episode_starts = np.zeros(0, dtype=np.int64)
        self.episode_lengths = np.zeros(0, dtype=np.int64)
        self.episodic_returns = np.zeros(0, dtype=np.float64)  # R_ep as observed (noise included)

    @property
    def n_episodes(self) -> int:
        return len(self.episode_starts)

    def add_episode(
        self,
        observations: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_observations: np.ndarray,
        terminated: bool,
        episodic_return: float,
    ) -> int:
        """Store one finished episode; only its last transition can be terminal (a time-out is not:
        its next state still has a value). Returns the episode's index in the buffer."""
        length = len(observations)
        if length > self.capacity:
            raise ValueError(f"an episode of {length} steps does not fit a buffer of {self.capacity}")
        if self.size + length > self.capacity:
            self._drop_oldest(self.size + length - self.capacity)
        rows = slice(self.size, self.size + length)
        self.observations[rows], self.actions[rows] = observations, actions
        self.rewards[rows], self.next_observations[rows] = rewards, next_observations
        self.terminals[rows] = 0.0
        self.terminals[self.size + length - 1] = float(terminated)
        self.episode_starts = np.append(self.episode_starts, self.size)
        self.episode_lengths = np.append(self.episode_lengths, length)
        self.episodic_returns = np.append(self.episodic_returns, episodic_return)
        self.size += length
        return self.n_episodes - 1

    def _drop_oldest(self, rows_needed: int) -> None:
        """FIFO over whole episodes; frees at least a tenth of the buffer so shifts are rare."""
        rows_needed = max(rows_needed, self.capacity // 10)
        ends = self.episode_starts + self.episode_lengths
        dropped = min(int(np.searchsorted(ends, rows_needed, side="left")) + 1, self.n_episodes)
        first_kept_row = int(ends[dropped - 1])
        kept = self.size - first_kept_row
        for array in (self.observations, self.actions, self.rewards, self.next_observations, self.terminals):
            array[:kept] = array[first_kept_row : self.size]
        self.size = kept
        self.episode_starts = self.episode_starts[dropped:] - first_kept_row
        self.episode_lengths = self.episode_lengths[dropped:]
        self.episodic_returns = self.episodic_returns[dropped:]

    def best_episodes(self, count: int) -> np.ndarray:
        """Indices of the `count` stored episodes with the highest episodic return (ties: the newer)."""
        order = np.lexsort((-np.arange(self.n_episodes), -self.episodic_returns))
        return order[:count]

    def sample(
        self, batch_size: int, rng: np.random.Generator, episodes: np.ndarray | None = None
    ) -> tuple[np.ndarray, ...]:
        """Uniform transitions of all stored episodes, or of `episodes` only: (observations, actions,
        rewards, next_observations, terminals)."""
        if episodes is None:
            rows = rng.integers(0, self.size, size=batch_size)
        else:
            candidate_rows, mask = self._rows(np.asarray(episodes))
            candidate_rows = candidate_rows[mask]
            rows = candidate_rows[rng.integers(0, len(candidate_rows), size=batch_size)]
        return (
            self.observations[rows],
            self.actions[rows],
            self.rewards[rows],
            self.next_observations[rows],
            self.terminals[rows],
        )

    def _rows(self, episodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Buffer row of every (episode, step) padded to the longest episode, and the [N,T] mask."""
        lengths = self.episode_lengths[episodes]
        steps = np.arange(lengths.max())
        mask = steps[None, :] < lengths[:, None]
        return np.where(mask, self.episode_starts[episodes][:, None] + steps[None, :], 0), mask

    def trajectories(
        self, episodes: np.ndarray | None = None, with_state_change: bool = False
    ) -> TrajectoryBatch:
        """The stored episodes (all by default) as the reward core's TrajectoryBatch, padded with 0.
        `with_state_change` makes each step's state [s, s - s'] (RRD's input in the authors' code)."""
        episodes = np.arange(self.n_episodes) if episodes is None else np.asarray(episodes)
        rows, mask = self._rows(episodes)
        states = self.observations[rows]
        if with_state_change:
            states = np.concatenate([states, states - self.next_observations[rows]], axis=-1)
        states = np.where(mask[..., None], states, 0.0).astype(np.float32)
        actions = self.actions[rows]
        actions = np.where(mask if actions.ndim == 2 else mask[..., None], actions, 0).astype(actions.dtype)
        return TrajectoryBatch(states, actions, self.episode_lengths[episodes].copy())

    def trajectory_source(self, with_state_change: bool = False) -> StoredTrajectories:
        """Every stored episode for a reward model's `partial_fit`, padded only where drawn: the
        whole store padded to its longest episode is hundreds of MB once most episodes are short."""
        return StoredTrajectories(self, with_state_change)

    def set_rewards(self, per_step_rewards: np.ndarray, episodes: np.ndarray | None = None) -> None:
        """Overwrite the stored rewards of `episodes` (all by default) with [N,T] per-step values."""
        episodes = np.arange(self.n_episodes) if episodes is None else np.asarray(episodes)
        rows, mask = self._rows(episodes)
        self.rewards[rows[mask]] = np.asarray(per_step_rewards)[mask]


@dataclass(frozen=True)
class StoredTrajectories:
    """The store's episodes as a TrajectorySource (sepsis_rl/reward/batch.py), as of its creation."""

    store: EpisodeReplay
    with_state_change: bool

    @property
    def lengths(self) -> np.ndarray:
        return self.store.episode_lengths

    def subset(self, indices: np.ndarray) -> TrajectoryBatch:
        return self.store.trajectories(indices, self.with_state_change)
