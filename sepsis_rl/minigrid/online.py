"""The online loop of Algorithm 1 on MiniGrid with PPO, for every method (paper appendix E.3, Table 8).

`ppo.n_envs` environments step together (gymnasium's vector API, reset in the same step an episode
ends); every `ppo.rollout_steps` frames per environment PPO computes GAE over the rollout and
updates. The methods differ only in the rewards that enter GAE:

- `ppo`: MiniGrid's episodic reward (0 at every step, 1 - 0.9 * steps / max_steps on success).
- `preference`, `ircr`, `rrd-biased`, `rrd-unbiased`: every finished episode enters the episode
  store whole, with its discrete actions (the preference transformer embeds an action index as the
  sepsis pipeline does). At the end of a rollout, once `reward_update_every` env frames have passed
  since it last did, the reward model trains on the store (sepsis_rl/online/credit.py); at the end
  of every rollout the episodes that ended in it are relabelled with the current model and their
  per-step rewards replace the episodic reward before GAE. Older stored episodes serve only
  as the reward model's trajectory space: PPO reads no stored reward twice, so none is refreshed.

An episode still running when the rollout ends keeps the environment's reward, 0, on its steps so
far: PPO uses each frame once, so those steps never see the episode's outcome except through the
value bootstrapped across rollouts, as for `ppo` itself. The paper gives no MiniGrid schedule; this
is ours (docs/minigrid.md).
"""

from __future__ import annotations

import time
from typing import Callable

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from sepsis_rl.minigrid.config import MiniGridOnlineConfig
from sepsis_rl.minigrid.env import make_minigrid_env
from sepsis_rl.minigrid.ppo import PPO, generalised_advantages
from sepsis_rl.online.credit import CreditSchedule, make_credit_assignment
from sepsis_rl.online.episodes import EpisodeReplay
from sepsis_rl.online.evaluation import EVAL_SEED_OFFSET, LearningCurve, OnlineResult
from sepsis_rl.runtime import resolve_device, seed_everything


def run_online(
    config: MiniGridOnlineConfig, method: str, seed: int, progress: Callable[..., None] | None = None
) -> OnlineResult:
    """Train PPO on `config.env` with `method`'s rewards for at least `config.steps` env steps
    (whole rollouts)."""
    rng = seed_everything(seed)
    device = resolve_device(config.device)
    n_envs, horizon = config.ppo.n_envs, config.ppo.rollout_steps
    envs = gym.vector.SyncVectorEnv(
        [lambda: make_minigrid_env(config.env) for _ in range(n_envs)], autoreset_mode=AutoresetMode.SAME_STEP
    )
    obs_dim, n_actions = envs.single_observation_space.shape[0], int(envs.single_action_space.n)
    agent = PPO(config.ppo, obs_dim, n_actions, device)
    credit = make_credit_assignment(
        method, config.preference, config.rrd, n_actions, discrete=True, seed=seed, device=device
    )
    store = EpisodeReplay(config.store_size, obs_dim, None) if credit is not None else None
    schedule = (
        CreditSchedule(
            credit,
            config.reward_update_every,
            config.reward_update_steps,
            config.reward_initial_steps,
            relabel_per_update=0,
        )
        if credit is not None
        else None
    )

    def evaluation_action(observation: np.ndarray) -> int:
        return int(agent.act(observation[None])[0][0])

    curve = LearningCurve(
        evaluation_action, make_minigrid_env(config.env), config.eval_episodes, seed + EVAL_SEED_OFFSET
    )
    curve.evaluate(0)
    rollout = {
        "obs": np.zeros((horizon, n_envs, obs_dim), np.float32),
        "actions": np.zeros((horizon, n_envs), np.int64),
        "log_probs": np.zeros((horizon, n_envs), np.float32),
        "values": np.zeros((horizon, n_envs), np.float32),
        "rewards": np.zeros((horizon, n_envs), np.float64),
        "ends": np.zeros((horizon, n_envs), np.float64),
    }
    # the running episode of each environment, for the store
    episodes = [{"observations": [], "actions": [], "next_observations": []} for _ in range(n_envs)]
    obs, _ = envs.reset(seed=seed)
    frames_per_update = n_envs * horizon
    n_updates = -(-config.steps // frames_per_update)
    started = time.perf_counter()
    evaluation_seconds, next_evaluation = 0.0, config.eval_every
    for update in range(1, n_updates + 1):
        ended = []  # (env, last rollout row, episode length) of the episodes that ended in this rollout
        for t in range(horizon):
            actions, log_probs, values = agent.act(obs)
            next_obs, rewards, terminated, truncated, info = envs.step(actions)
            done = terminated | truncated
            rollout["obs"][t], rollout["actions"][t] = obs, actions
            rollout["log_probs"][t], rollout["values"][t] = log_probs, values
            rollout["rewards"][t], rollout["ends"][t] = rewards, done
            if store is not None:
                final_obs = next_obs.copy()  # an ended episode's own last observation, not the reset's
                for env_index in np.flatnonzero(done):
                    final_obs[env_index] = info["final_obs"][env_index]
                for env_index, episode in enumerate(episodes):
                    episode["observations"].append(obs[env_index])
                    episode["actions"].append(actions[env_index])
                    episode["next_observations"].append(final_obs[env_index])
            for env_index in np.flatnonzero(done):
                curve.train_successes.append(float(info["final_info"]["success"][env_index]))
                if store is not None:
                    episode = episodes[env_index]
                    length = len(episode["actions"])
                    store.add_episode(
                        np.asarray(episode["observations"]),
                        np.asarray(episode["actions"]),
                        np.zeros(length),
                        np.asarray(episode["next_observations"]),
                        terminated=bool(terminated[env_index]),
                        episodic_return=float(rewards[env_index]),
                    )
                    ended.append((env_index, t, length))
                    episodes[env_index] = {key: [] for key in episode}
            obs = next_obs

        if schedule is not None and store.n_episodes > 0:
            if schedule.due(update * frames_per_update):
                schedule.update(store, update * frames_per_update, relabel_stored=False)
            new = store.n_episodes - len(ended) + np.arange(len(ended))  # the newest episodes are these
            schedule.stored(store, new)
            # their relabelled rewards replace the episodic reward on the rollout's rows
            rollout["rewards"][:] = 0.0
            for (env_index, last_row, length), index in zip(ended, new):
                first_row = max(last_row - length + 1, 0)
                end = store.episode_starts[index] + length
                rows_in_rollout = last_row - first_row + 1
                rollout["rewards"][first_row : last_row + 1, env_index] = store.rewards[
                    end - rows_in_rollout : end
                ]
        advantages, returns = generalised_advantages(
            rollout["rewards"],
            rollout["values"],
            rollout["ends"],
            agent.value(obs),
            config.ppo.gamma,
            config.ppo.gae_lambda,
        )
        agent.update(
            rollout["obs"],
            rollout["actions"],
            rollout["log_probs"],
            rollout["values"],
            advantages,
            returns,
            rng,
        )
        step = update * frames_per_update
        if step >= next_evaluation or update == n_updates:
            evaluation_started = time.perf_counter()
            curve.evaluate(step)
            evaluation_seconds += time.perf_counter() - evaluation_started
            next_evaluation = (step // config.eval_every + 1) * config.eval_every
        if progress is not None:
            progress(step, n_updates * frames_per_update, success=curve.rows[-1]["success_rate"])
    training_seconds = time.perf_counter() - started - evaluation_seconds
    envs.close()
    return OnlineResult(
        curve=curve.frame(),
        steps_per_second=n_updates * frames_per_update / training_seconds,
        credit_seconds=schedule.seconds if schedule else 0.0,
        wall_seconds=time.perf_counter() - started,
        agent=agent,
        replay=store,
    )
