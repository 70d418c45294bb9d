"""PointMaze with an episodic reward (paper section 5.1, appendix C.1).

The gymnasium-robotics map is built with `continuing_task=False` (an episode ends when the ball is
within 0.45 of the goal) and at most 100 steps; the plain maps draw a new start and goal at every
reset. The observation seen by the agent is the ball's position and velocity joined with the goal.

The episodic reward is 0 at every step; the last step of an episode gets +1 on success and otherwise
minus the final distance to the goal, optionally plus uniform noise (section 5.2: R'_ep = R_ep + xi,
xi ~ U(-n, n)). The noise-free value is kept in `info["episodic_reward"]` for evaluation, and the
environment's own dense reward (exp(-distance)) in `info["dense_reward"]` for the `sac-dense`
reference.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sepsis_rl.errors import ParameterError, UserInputError

MAZE_IDS = {
    "umaze": "PointMaze_UMaze-v3",
    "open": "PointMaze_Open-v3",
    "medium": "PointMaze_Medium-v3",
    "large": "PointMaze_Large-v3",
}
MAX_EPISODE_STEPS = 100


class EpisodicReward(gym.Wrapper):
    """0 each step; at the end +1 on success, else -||achieved - goal||, plus U(-noise, noise)."""

    def __init__(self, env: gym.Env, reward_noise: float = 0.0, seed: int | None = None):
        super().__init__(env)
        if reward_noise < 0:
            raise ParameterError("reward_noise", f"must be >= 0, got {reward_noise}")
        self.reward_noise = reward_noise
        self.noise_rng = np.random.default_rng(seed)

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict]:
        observation, dense_reward, terminated, truncated, info = self.env.step(action)
        info["dense_reward"] = float(dense_reward)
        if not (terminated or truncated):
            return observation, 0.0, terminated, truncated, info
        distance = float(np.linalg.norm(observation["achieved_goal"] - observation["desired_goal"]))
        episodic_reward = 1.0 if info.get("success", False) else -distance
        info["episodic_reward"] = episodic_reward
        noise = (
            self.noise_rng.uniform(-self.reward_noise, self.reward_noise) if self.reward_noise > 0 else 0.0
        )
        return observation, episodic_reward + noise, terminated, truncated, info


class GoalObservation(gym.ObservationWrapper):
    """The dict observation flattened to [x, y, vx, vy, goal_x, goal_y] (float32)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        size = env.observation_space["observation"].shape[0] + env.observation_space["desired_goal"].shape[0]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)

    def observation(self, observation: dict) -> np.ndarray:
        return np.concatenate([observation["observation"], observation["desired_goal"]]).astype(np.float32)


def make_maze_env(maze: str = "medium", reward_noise: float = 0.0, seed: int | None = None) -> gym.Env:
    """The PointMaze map `maze` with the episodic reward and the goal-joined observation."""
    if maze not in MAZE_IDS:
        raise ParameterError("maze", f"unknown maze {maze!r} (use {', '.join(MAZE_IDS)})")
    try:
        with contextlib.redirect_stderr(io.StringIO()):  # its import prints a notice about the Adroit envs
            import gymnasium_robotics
    except ImportError:
        raise UserInputError(
            "sepsis-rl maze needs gymnasium-robotics: pip install 'sepsis-rl[maze]'"
        ) from None
    gym.register_envs(gymnasium_robotics)
    env = gym.make(
        MAZE_IDS[maze], continuing_task=False, reward_type="dense", max_episode_steps=MAX_EPISODE_STEPS
    )
    # gymnasium-robotics writes the maze model to a temporary file it never removes; MuJoCo has read it
    Path(env.unwrapped.tmp_xml_file_path).unlink(missing_ok=True)
    env = GoalObservation(EpisodicReward(env, reward_noise=reward_noise, seed=seed))
    env.action_space.seed(seed)
    return env
