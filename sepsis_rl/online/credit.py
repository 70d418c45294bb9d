"""Credit assignment in the online loops of Algorithm 1: how each method turns the stored episodes'
episodic returns into per-step rewards, and the schedule on which the learned ones are refit and
the stored rewards rewritten. Shared by PointMaze (SAC) and MiniGrid (PPO); the reward models are
the reward core's (sepsis_rl/reward/), unchanged.

- `preference`: the preference model is trained on the store's trajectories, labelled against the
  store's trajectory space (eqs. 6-7); stored steps get r_t = R_ep * P(y | tau_1:t) (eq. 11).
- `ircr`: every step gets its trajectory's normalised return over the store (Gangwani et al.).
- `rrd-biased` / `rrd-unbiased`: the RRD return decomposition (Ren et al., 2022). As in the
  authors' code (PointMaze/algorithm/rrd.py) its network reads r(s, a, s - s'): the store hands it
  states [s, s - s'].
- gamma-return (`gamma_return_rewards`): every step gets R_ep * gamma^(T-1-t) when its episode ends
  (the authors' `pre='none'`, learner/fetch.py); fixed once stored, no model.

The schedule (`CreditSchedule`): every `reward_update_every` env steps the model trains
`reward_update_steps` gradient steps on the whole store (`reward_initial_steps` the first time),
then `relabel_per_update` stored episodes are relabelled round-robin (all of them the first time),
so that old rewards follow the model as it changes; an episode stored after the first fit is
relabelled when it arrives. PPO (MiniGrid) relabels only the episodes of its current rollout. The authors instead recompute eq. 11 for every sampled SAC batch and
take one reward-model step of 256 prefixes per SAC step (learner/fetch.py); on CPU that step costs
about 0.9 s, so the defaults are smaller (docs/maze.md, docs/minigrid.md).
"""

from __future__ import annotations

import time
from typing import Protocol

import numpy as np
import torch

from sepsis_rl.online.episodes import EpisodeReplay
from sepsis_rl.reward.batch import TrajectoryBatch, TrajectorySource
from sepsis_rl.reward.config import PreferenceConfig, RRDConfig
from sepsis_rl.reward.ircr import ircr_rewards
from sepsis_rl.reward.preference import PreferenceRewardModel
from sepsis_rl.reward.rrd import RRDRewardModel
from sepsis_rl.reward.training import in_chunks

RELABEL_CHUNK = 256  # trajectories per causal pass when the whole store is relabelled


class CreditAssignment(Protocol):
    """How a method turns the store's episodic returns into per-step rewards."""

    state_change: bool  # whether its trajectories carry [s, s - s'] as states

    def fit(self, trajectories: TrajectorySource, episodic_return: np.ndarray, n_steps: int) -> None:
        """Learn from the store's trajectory space (continue training for `n_steps`)."""

    def rewards(self, batch: TrajectoryBatch, episodic_return: np.ndarray) -> np.ndarray:
        """[N,T] rewards for the trajectories of `batch`."""


class PreferenceCredit:
    """eqs. 6-11: labels against the store's [min, max] of R_ep, r_t = R_ep * P(y | tau_1:t)."""

    state_change = False

    def __init__(self, config: PreferenceConfig, action_size: int, discrete: bool, device: torch.device):
        self.model = PreferenceRewardModel(config, action_size, discrete=discrete, device=device)

    def fit(self, trajectories: TrajectorySource, episodic_return: np.ndarray, n_steps: int) -> None:
        self.model.partial_fit(
            trajectories, episodic_return, n_steps, low=episodic_return.min(), high=episodic_return.max()
        )

    def rewards(self, batch: TrajectoryBatch, episodic_return: np.ndarray) -> np.ndarray:
        return self.model.relabel(batch, episodic_return)


class IRCRCredit:
    """Every step gets z(R_ep) of eq. 6 over the store's returns as of the last `fit`."""

    state_change = False

    def fit(self, trajectories: TrajectorySource, episodic_return: np.ndarray, n_steps: int) -> None:
        self.low, self.high = float(episodic_return.min()), float(episodic_return.max())

    def rewards(self, batch: TrajectoryBatch, episodic_return: np.ndarray) -> np.ndarray:
        return ircr_rewards(batch.lengths, episodic_return, self.low, self.high)


class RRDCredit:
    """The learned return decomposition of RRD on (s, a, s - s'); biased or unbiased estimator."""

    state_change = True

    def __init__(
        self, config: RRDConfig, action_size: int, discrete: bool, unbiased: bool, device: torch.device
    ):
        self.model = RRDRewardModel(config, action_size, discrete=discrete, unbiased=unbiased, device=device)

    def fit(self, trajectories: TrajectorySource, episodic_return: np.ndarray, n_steps: int) -> None:
        self.model.partial_fit(trajectories, episodic_return, n_steps)

    def rewards(self, batch: TrajectoryBatch, episodic_return: np.ndarray) -> np.ndarray:
        return self.model.predict(batch)


def make_credit_assignment(
    method: str,
    preference: PreferenceConfig,
    rrd: RRDConfig,
    action_size: int,
    discrete: bool,
    seed: int,
    device: torch.device,
) -> CreditAssignment | None:
    """None for the methods whose rewards are fixed when the episode is stored. The reward model is
    seeded with the run's seed; `action_size` is the number of actions when `discrete`."""
    if method == "preference":
        return PreferenceCredit(preference.model_copy(update={"seed": seed}), action_size, discrete, device)
    if method == "ircr":
        return IRCRCredit()
    if method in ("rrd-biased", "rrd-unbiased"):
        return RRDCredit(
            rrd.model_copy(update={"seed": seed}),
            action_size,
            discrete,
            unbiased=method == "rrd-unbiased",
            device=device,
        )
    return None


def gamma_return_rewards(length: int, episodic_return: float, gamma: float) -> np.ndarray:
    """[T] rewards R_ep * gamma^(T-1-t): the last step gets R_ep, each earlier one gamma times less."""
    return episodic_return * gamma ** np.arange(length - 1, -1, -1, dtype=np.float64)


def relabel(credit: CreditAssignment, store: EpisodeReplay, episodes: np.ndarray) -> None:
    """Rewrite the stored rewards of `episodes` from the current reward model, a chunk at a time."""
    for rows in in_chunks(len(episodes), RELABEL_CHUNK):
        chunk = episodes[rows]
        batch = store.trajectories(chunk, with_state_change=credit.state_change)
        store.set_rewards(credit.rewards(batch, store.episodic_returns[chunk]), chunk)


class CreditSchedule:
    """When the reward model trains and which stored episodes get their rewards rewritten (module
    docstring); `seconds` is the time it has spent, training and relabelling."""

    def __init__(
        self,
        credit: CreditAssignment,
        update_every: int,
        update_steps: int,
        initial_steps: int,
        relabel_per_update: int,
    ):
        self.credit = credit
        self.update_every, self.update_steps = update_every, update_steps
        self.initial_steps, self.relabel_per_update = initial_steps, relabel_per_update
        self.fitted, self.cursor, self.seconds = False, 0, 0.0
        self.next_due = 0  # env steps of training at which the next update is due

    def due(self, steps_since_start: int) -> bool:
        """Whether an update is due after `steps_since_start` env steps of training (0 is the first):
        `update_every` steps after the last one, whether the loop asks every step (SAC) or every
        rollout (PPO)."""
        return steps_since_start >= self.next_due

    def stored(self, store: EpisodeReplay, episodes: np.ndarray) -> None:
        """New episodes at `episodes`: their rewards from the current model, once there is one."""
        if self.fitted and len(episodes):
            started = time.perf_counter()
            relabel(self.credit, store, episodes)
            self.seconds += time.perf_counter() - started

    def update(self, store: EpisodeReplay, steps_since_start: int, relabel_stored: bool = True) -> None:
        """Train on the whole store, then relabel the next episodes of the round-robin (unless
        `relabel_stored` is false: PPO never reads a stored reward again); the next update is due
        `update_every` env steps after `steps_since_start`."""
        started = time.perf_counter()
        self.next_due = steps_since_start + self.update_every
        n_steps = self.update_steps if self.fitted else self.initial_steps
        self.credit.fit(store.trajectory_source(self.credit.state_change), store.episodic_returns, n_steps)
        if relabel_stored:
            n_relabelled = min(self.relabel_per_update, store.n_episodes) if self.fitted else store.n_episodes
            relabel(self.credit, store, (self.cursor + np.arange(n_relabelled)) % store.n_episodes)
            self.cursor = (self.cursor + n_relabelled) % store.n_episodes
        self.fitted = True
        self.seconds += time.perf_counter() - started
