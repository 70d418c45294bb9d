"""The online loop of Algorithm 1 on PointMaze, for every method (paper section 5.1, Figure 2).

Each environment step is followed by one SAC update on transitions drawn from the episode store
(after the warm-up). Episodes enter the store whole. The methods differ only in the reward stored
with each transition (credit assignment and its schedule: sepsis_rl/online/credit.py):

- `sac`: the raw episodic reward (0 at every step, R_ep at the last).
- `sac-gamma-return`: R_ep * gamma^(T-1-t) on every step (the authors' `pre='none'` baseline).
- `sac-dense`: the environment's dense reward exp(-distance), minus 1 (see `DENSE_SHIFT`).
- `preference`, `ircr`, `rrd-biased`, `rrd-unbiased`: the learned or normalised rewards, refreshed
  on the schedule; `ircr` also draws half of each SAC batch from the `ircr_best_episodes` stored
  episodes with the best returns, as the authors' IRCR buffer does (a heap of the 10 best).
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from sepsis_rl.maze.config import OnlineConfig
from sepsis_rl.maze.env import make_maze_env
from sepsis_rl.maze.sac import SAC
from sepsis_rl.online.credit import CreditSchedule, gamma_return_rewards, make_credit_assignment
from sepsis_rl.online.episodes import EpisodeReplay
from sepsis_rl.online.evaluation import EVAL_SEED_OFFSET, LearningCurve, OnlineResult
from sepsis_rl.runtime import resolve_device, seed_everything

# exp(-distance) is positive, so with an episode that ends at the goal an agent collects more by
# hovering just outside the 0.45 radius than by arriving; exp(-distance) - 1 <= 0 makes arriving best.
DENSE_SHIFT = -1.0


def sample_batch(
    replay: EpisodeReplay, batch_size: int, rng: np.random.Generator, best_episodes: int
) -> tuple[np.ndarray, ...]:
    """SAC's batch: uniform, or half uniform and half from the `best_episodes` best stored episodes."""
    if best_episodes == 0:
        return replay.sample(batch_size, rng)
    uniform = replay.sample(batch_size - batch_size // 2, rng)
    best = replay.sample(batch_size // 2, rng, episodes=replay.best_episodes(best_episodes))
    return tuple(np.concatenate(parts) for parts in zip(uniform, best))


def run_online(
    config: OnlineConfig, method: str, seed: int, progress: Callable[..., None] | None = None
) -> OnlineResult:
    """Train SAC on `config.maze` with `method`'s rewards for `config.steps` steps (Algorithm 1)."""
    rng = seed_everything(seed)
    device = resolve_device(config.device)
    env = make_maze_env(config.maze, config.reward_noise, seed=seed)
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    agent = SAC(config.sac, obs_dim, action_dim, device)
    replay = EpisodeReplay(config.sac.buffer_size, obs_dim, action_dim)
    credit = make_credit_assignment(
        method, config.preference, config.rrd, action_dim, discrete=False, seed=seed, device=device
    )
    schedule = (
        CreditSchedule(
            credit,
            config.reward_update_every,
            config.reward_update_steps,
            config.reward_initial_steps,
            config.relabel_per_update,
        )
        if credit is not None
        else None
    )
    best_episodes = config.ircr_best_episodes if method == "ircr" else 0
    warmup = config.sac.warmup_steps
    curve = LearningCurve(
        lambda obs: agent.act(obs, deterministic=True),
        make_maze_env(config.maze, seed=seed + EVAL_SEED_OFFSET),
        config.eval_episodes,
        seed + EVAL_SEED_OFFSET,
    )
    curve.evaluate(0)
    episode: dict[str, list] = {"observations": [], "actions": [], "rewards": [], "next_observations": []}
    obs, _ = env.reset(seed=seed)
    started = time.perf_counter()
    warmup_ended_at, evaluation_seconds = None, 0.0  # steps/s after the warm-up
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
            if method == "sac-gamma-return":
                episode["rewards"] = gamma_return_rewards(len(episode["rewards"]), reward, config.sac.gamma)
            index = replay.add_episode(
                *(np.asarray(values) for values in episode.values()),
                terminated=terminated,
                episodic_return=reward,
            )
            if schedule:
                schedule.stored(replay, np.array([index]))
            curve.train_successes.append(float(info["success"]))
            episode = {key: [] for key in episode}
            obs, _ = env.reset()

        if step > warmup and replay.size > 0:
            if schedule and schedule.due(step - warmup - 1):
                schedule.update(replay, step - warmup - 1)
            agent.update(*sample_batch(replay, config.sac.batch_size, rng, best_episodes))

        if step % config.eval_every == 0 or step == config.steps:
            evaluation_started = time.perf_counter()
            curve.evaluate(step)
            if warmup_ended_at is not None:
                evaluation_seconds += time.perf_counter() - evaluation_started
        if progress is not None and (step % progress_every == 0 or step == config.steps):
            progress(step, config.steps, success=curve.rows[-1]["success_rate"])
    training_seconds = time.perf_counter() - warmup_ended_at - evaluation_seconds if warmup_ended_at else 0.0
    return OnlineResult(
        curve=curve.frame(),
        steps_per_second=(config.steps - warmup) / training_seconds if training_seconds > 0 else float("nan"),
        credit_seconds=schedule.seconds if schedule else 0.0,
        wall_seconds=time.perf_counter() - started,
        agent=agent,
        replay=replay,
    )
