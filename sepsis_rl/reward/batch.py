"""TrajectoryBatch: variable-length trajectories padded to one array, the reward core's input.

Generic on purpose (no sepsis names): float states, discrete (int) or continuous (float) actions,
and a length per trajectory. Rows past a trajectory's length are padding (zeros) and are masked.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sepsis_rl.errors import UserInputError


class TrajectorySource(Protocol):
    """What an online `partial_fit` reads: every trajectory's length, and the few that its steps
    draw as a batch. A TrajectoryBatch is one; the online loops' episode store is another, which
    pads only the trajectories asked for."""

    @property
    def lengths(self) -> np.ndarray: ...

    def subset(self, indices: np.ndarray) -> TrajectoryBatch: ...


@dataclass(frozen=True)
class TrajectoryBatch:
    """N trajectories padded to T steps: states [N,T,D] float32, actions [N,T] int64 or [N,T,A]
    float32, lengths [N] int64 (each >= 1)."""

    states: np.ndarray
    actions: np.ndarray
    lengths: np.ndarray

    def __post_init__(self) -> None:
        if self.states.ndim != 3 or self.actions.shape[:2] != self.states.shape[:2]:
            raise ValueError(
                f"states {self.states.shape} and actions {self.actions.shape} do not match as [N,T,...]"
            )
        n_trajectories, max_length = self.states.shape[:2]
        if (
            self.lengths.shape != (n_trajectories,)
            or (self.lengths < 1).any()
            or (self.lengths > max_length).any()
        ):
            raise ValueError(f"lengths must be N={n_trajectories} values in 1..{max_length}")

    @property
    def discrete(self) -> bool:
        return self.actions.ndim == 2

    @property
    def n_trajectories(self) -> int:
        return self.states.shape[0]

    @property
    def max_length(self) -> int:
        return self.states.shape[1]

    @property
    def mask(self) -> np.ndarray:
        """[N,T] bool, true on real steps."""
        return np.arange(self.max_length)[None, :] < self.lengths[:, None]

    def flatten(self, values: np.ndarray) -> np.ndarray:
        """[N,T] per-step values back to the row order of `from_flat` ([sum(lengths)])."""
        return np.asarray(values)[self.mask]

    def subset(self, indices: np.ndarray) -> TrajectoryBatch:
        """The trajectories at `indices`, trimmed to their longest length."""
        lengths = self.lengths[indices]
        width = int(lengths.max())
        return TrajectoryBatch(self.states[indices, :width], self.actions[indices, :width], lengths)

    @classmethod
    def from_flat(cls, episode_ids: np.ndarray, states: np.ndarray, actions: np.ndarray) -> TrajectoryBatch:
        """Pad row-per-step arrays (rows sorted by episode, then step) into a batch."""
        episode_ids = np.asarray(episode_ids)
        if len(episode_ids) == 0:
            raise UserInputError("trajectories: no rows")
        starts = np.flatnonzero(np.r_[True, episode_ids[1:] != episode_ids[:-1]])
        if len(np.unique(episode_ids)) != len(starts):
            first_bad = next(
                i for i in range(1, len(starts)) if episode_ids[starts[i]] in episode_ids[: starts[i]]
            )
            raise UserInputError(
                f"trajectories: rows of episode {episode_ids[starts[first_bad]]} are not "
                f"contiguous (row {starts[first_bad]}); sort by episode, then step"
            )
        lengths = np.diff(np.r_[starts, len(episode_ids)])
        row_episode = np.repeat(np.arange(len(starts)), lengths)
        row_step = np.arange(len(episode_ids)) - np.repeat(starts, lengths)
        padded_states = np.zeros((len(starts), lengths.max(), states.shape[1]), dtype=np.float32)
        padded_states[row_episode, row_step] = states
        actions = np.asarray(actions)
        action_dtype = np.int64 if actions.ndim == 1 else np.float32
        padded_actions = np.zeros((len(starts), lengths.max(), *actions.shape[1:]), dtype=action_dtype)
        padded_actions[row_episode, row_step] = actions
        return cls(padded_states, padded_actions, lengths.astype(np.int64))
