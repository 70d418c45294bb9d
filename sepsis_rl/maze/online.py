"""The online loop of Algorithm 1 on PointMaze, for every method (paper section 5.1, Figure 2).

Each environment step is followed by one SAC update on transitions drawn from the replay buffer
(after the warm-up). Episodes enter the buffer whole. The methods differ only in the reward stored
with each transition:

- `sac`: the raw episodic reward (0 at every step, R_ep at the last).
- `sac-dense`: the environment's dense reward exp(-distance), minus 1 (see `DENSE_SHIFT`).
- `preference`: every `reward_update_every` steps the preference model is trained on the buffer's
  trajectories, labelled against the buffer's trajectory space (eqs. 6-7), and stored transitions
  get r_t = R_ep * P(y | tau_1:t) from one causal pass over their trajectory (eq. 11): every
  episode when it arrives, and `relabel_per_update` stored episodes at each update, round-robin,
  so that old rewards follow the model as it changes (all of them at the first update).
- `ircr`: every step gets its trajectory's normalised return over the buffer (Gangwani et al.).
- `rrd-biased` / `rrd-unbiased`: the RRD return decomposition (Ren et al., 2022), trained and
  refreshed on the same schedule as the preference model.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np
import pandas as pd
import torch

from sepsis_rl.maze.config import OnlineConfig
from sepsis_rl.maze.env import make_maze_env
from sepsis_rl.maze.replay import EpisodeReplay
from sepsis_rl.maze.sac import SAC
from sepsis_rl.reward.batch import TrajectoryBatch
from sepsis_rl.reward.config import PreferenceConfig, RRDConfig
from sepsis_rl.reward.ircr import ircr_rewards
from sepsis_rl.reward.preference import PreferenceRewardModel
from sepsis_rl.reward.rrd import RRDRewardModel
from sepsis_rl.reward.training import in_chunks
from sepsis_rl.runtime import resolve_device, seed_everything

# exp(-distance) is positive, so with an episode that ends at the goal an agent collects more by
# hovering just outside the 0.45 radius than by arriving; exp(-distance) - 1 <= 0 makes arriving best.
DENSE_SHIFT = -1.0
RELABEL_CHUNK = 256  # trajectories per causal pass when the whole buffer is relabelled
EVAL_SEED_OFFSET = 1_000_003  # evaluation episodes come from their own stream, the same at every evaluation


class CreditAssignment(Protocol):
    """How a method turns the buffer's episodic returns into per-step rewards."""

    def fit(self, batch: TrajectoryBatch, episodic_return: np.ndarray, n_steps: int) -> None:
        """Learn from the buffer's trajectory space (continue training for `n_steps`)."""

    def rewards(self, batch: TrajectoryBatch, episodic_return: np.ndarray) -> np.ndarray:
        """[N,T] rewards for the trajectories of `batch`."""


class PreferenceCredit:
    """eqs. 6-11: labels against the buffer's [min, max] of R_ep, r_t = R_ep * P(y | tau_1:t)."""

    def __init__(self, config: PreferenceConfig, action_dim: int, device: torch.device):
        self.model = PreferenceRewardModel(config, action_dim, discrete=False, device=device)

    def fit(self, batch: TrajectoryBatch, episodic_return: np.ndarray, n_steps: int) -> None:
        self.model.partial_fit(
            batch, episodic_return, n_steps, low=episodic_return.min(), high=episodic_return.max()
        )

    def rewards(self, batch: TrajectoryBatch, episodic_return: np.ndarray) -> np.ndarray:
        return self.model.relabel(batch, episodic_return)


class IRCRCredit:
    """Every step gets z(R_ep) of eq. 6 over the buffer's returns as of the last `fit`."""

    def fit(self, batch: TrajectoryBatch, episodic_return: np.ndarray, n_steps: int) -> None:
        self.low, self.high = float(episodic_return.min()), float(episodic_return.max())

    def rewards(self, batch: TrajectoryBatch, episodic_return: np.ndarray) -> np.ndarray:
        return ircr_rewards(batch.lengths, episodic_return, self.low, self.high)


class RRDCredit:
    """The learned return decomposition of RRD; biased or unbiased estimator of R_ep."""

    def __init__(self, config: RRDConfig, action_dim: int, unbiased: bool, device: torch.device):
        self.model = RRDRewardModel(config, action_dim, discrete=False, unbiased=unbiased, device=device)

    def fit(self, batch: TrajectoryBatch, episodic_return: np.ndarray, n_steps: int) -> None:
        self.model.partial_fit(batch, episodic_return, n_steps)

    def rewards(self, batch: TrajectoryBatch, episodic_return: np.ndarray) -> np.ndarray:
        return self.model.predict(batch)


def make_credit_assignment(
    method: str, config: OnlineConfig, action_dim: int, seed: int, device: torch.device
) -> CreditAssignment | None:
    """None for the methods whose rewards are fixed when the episode is stored (sac, sac-dense).
    The reward model is seeded with the run's seed."""
    if method == "preference":
        return PreferenceCredit(config.preference.model_copy(update={"seed": seed}), action_dim, device)
    if method == "ircr":
        return IRCRCredit()
    if method in ("rrd-biased", "rrd-unbiased"):
        return RRDCredit(
            config.rrd.model_copy(update={"seed": seed}),
            action_dim,
            unbiased=method == "rrd-unbiased",
            device=device,
        )
    return None


def relabel(credit: CreditAssignment, replay: EpisodeReplay, episodes: np.ndarray) -> None:
    """Rewrite the stored rewards of `episodes` from the current reward model, a chunk at a time."""
    for rows in in_chunks(len(episodes), RELABEL_CHUNK):
        chunk = episodes[rows]
        replay.set_rewards(credit.rewards(replay.trajectories(chunk), replay.episodic_returns[chunk]), chunk)


def evaluate(agent: SAC, env, episodes: int, seed: int) -> tuple[float, float]:
    """Mean noise-free episodic reward and success rate of the deterministic policy."""
    rewards, successes = [], []
    obs, _ = env.reset(seed=seed)
    for _ in range(episodes):
        while True:
            obs, _, terminated, truncated, info = env.step(agent.act(obs, deterministic=True))
            if terminated or truncated:
                rewards.append(info["episodic_reward"])
                successes.append(float(info["success"]))
                obs, _ = env.reset()
                break
    return float(np.mean(rewards)), float(np.mean(successes))


@dataclass
class OnlineResult:
    """Evaluation curve (step, episodic_reward, success_rate, train_success_rate), timings, the agent."""

    curve: pd.DataFrame
    steps_per_second: float  # training steps after the warm-up (with SAC updates), evaluation excluded
    credit_seconds: float  # of which spent training reward models and relabelling
    wall_seconds: float
    agent: SAC
    replay: EpisodeReplay  # with the rewards as last assigned


def run_online(
    config: OnlineConfig, method: str, seed: int, progress: Callable[..., None] | None = None
) -> OnlineResult:
    """Train SAC on `config.maze` with `method`'s rewards for `config.steps` steps (Algorithm 1)."""
    rng = seed_everything(seed)
    device = resolve_device(config.device)
    env = make_maze_env(config.maze, config.reward_noise, seed=seed)
    eval_env = make_maze_env(config.maze, seed=seed + EVAL_SEED_OFFSET)
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    agent = SAC(config.sac, obs_dim, action_dim, device)
    replay = EpisodeReplay(config.sac.buffer_size, obs_dim, action_dim)
    credit = make_credit_assignment(method, config, action_dim, seed, device)
    warmup = config.sac.warmup_steps
    credit_fitted, relabel_cursor = False, 0

    def evaluation_row(step: int) -> dict[str, float]:
        episodic_reward, success_rate = evaluate(
            agent, eval_env, config.eval_episodes, seed + EVAL_SEED_OFFSET
        )
        recent = train_successes[-config.eval_episodes :]
        return {
            "step": step,
            "episodic_reward": episodic_reward,
            "success_rate": success_rate,
            "train_success_rate": float(np.mean(recent)) if recent else np.nan,
        }

    train_successes: list[float] = []
    curve = [evaluation_row(0)]
    episode: dict[str, list] = {"observations": [], "actions": [], "rewards": [], "next_observations": []}
    obs, _ = env.reset(seed=seed)
    started = time.perf_counter()
    warmup_ended_at, evaluation_seconds, credit_seconds = None, 0.0, 0.0  # steps/s after the warm-up
    progress_every = max(config.steps // 200, 1)
    for step in range(1, config.steps + 1):
        if step == warmup + 1:
            warmup_ended_at = time.perf_counter()
        action = env.action_space.sample() if step <= warmup else agent.act(obs)
        next_obs, reward, terminated, truncated, info = env.step(action)
        episode["observations"].append(obs)
        episode["actions"].append(action)
        episode["rewards"].append(info["dense_reward"] + DENSE_SHIFT if method == "sac-dense" else reward)
        episode["next_observations"].append(next_obs)
        obs = next_obs
        if terminated or truncated:
            index = replay.add_episode(
                *(np.asarray(values) for values in episode.values()),
                terminated=terminated,
                episodic_return=reward,
            )
            if credit_fitted:
                credit_started = time.perf_counter()
                relabel(credit, replay, np.array([index]))
                credit_seconds += time.perf_counter() - credit_started
            train_successes.append(float(info["success"]))
            episode = {key: [] for key in episode}
            obs, _ = env.reset()

        if step > warmup and replay.size > 0:
            if credit is not None and (step - warmup - 1) % config.reward_update_every == 0:
                credit_started = time.perf_counter()
                n_steps = config.reward_update_steps if credit_fitted else config.reward_initial_steps
                credit.fit(replay.trajectories(), replay.episodic_returns, n_steps)
                n_relabelled = (
                    min(config.relabel_per_update, replay.n_episodes) if credit_fitted else replay.n_episodes
                )
                relabel(credit, replay, (relabel_cursor + np.arange(n_relabelled)) % replay.n_episodes)
                relabel_cursor = (relabel_cursor + n_relabelled) % replay.n_episodes
                credit_fitted = True
                credit_seconds += time.perf_counter() - credit_started
            agent.update(*replay.sample(config.sac.batch_size, rng))

        if step % config.eval_every == 0 or step == config.steps:
            evaluation_started = time.perf_counter()
            curve.append(evaluation_row(step))
            if warmup_ended_at is not None:
                evaluation_seconds += time.perf_counter() - evaluation_started
        if progress is not None and (step % progress_every == 0 or step == config.steps):
            progress(step, config.steps, success=curve[-1]["success_rate"])
    training_seconds = time.perf_counter() - warmup_ended_at - evaluation_seconds if warmup_ended_at else 0.0
    return OnlineResult(
        curve=pd.DataFrame(curve),
        steps_per_second=(config.steps - warmup) / training_seconds if training_seconds > 0 else float("nan"),
        credit_seconds=credit_seconds,
        wall_seconds=time.perf_counter() - started,
        agent=agent,
        replay=replay,
    )
