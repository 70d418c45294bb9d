"""The episodic-reward wrapper on hand-made episodes, and the real PointMaze construction."""

import gymnasium as gym
import numpy as np
import pytest

from sepsis_rl.errors import UserInputError
from sepsis_rl.maze.env import MAX_EPISODE_STEPS, EpisodicReward, GoalObservation, make_maze_env


class ScriptedGoalEnv(gym.Env):
    """A stand-in for PointMaze: the ball's positions are scripted; it ends like the real map
    (terminated within 0.45 of the goal) or, with `fail_at`, terminated without success."""

    observation_space = gym.spaces.Dict(
        {
            "observation": gym.spaces.Box(-np.inf, np.inf, (4,)),
            "achieved_goal": gym.spaces.Box(-np.inf, np.inf, (2,)),
            "desired_goal": gym.spaces.Box(-np.inf, np.inf, (2,)),
        }
    )
    action_space = gym.spaces.Box(-1.0, 1.0, (2,))

    def __init__(self, positions, goal=(0.0, 0.0), fail_at=None):
        self.positions = [np.asarray(p, dtype=np.float64) for p in positions]
        self.goal = np.asarray(goal, dtype=np.float64)
        self.fail_at = fail_at

    def _observation(self):
        position = self.positions[self.t]
        return {
            "observation": np.r_[position, 0.0, 0.0],
            "achieved_goal": position,
            "desired_goal": self.goal,
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._observation(), {}

    def step(self, action):
        self.t += 1
        distance = np.linalg.norm(self.positions[self.t] - self.goal)
        success = bool(distance <= 0.45)
        terminated = success or self.t == self.fail_at
        return self._observation(), float(np.exp(-distance)), terminated, False, {"success": success}


def rollout(env):
    env.reset(seed=0)
    rewards, infos = [], []
    while True:
        _, reward, terminated, truncated, info = env.step(np.zeros(2))
        rewards.append(reward)
        infos.append(info)
        if terminated or truncated:
            return rewards, infos, terminated, truncated


def test_success_gets_plus_one_at_the_end_only():
    env = EpisodicReward(ScriptedGoalEnv([(3, 0), (2, 0), (1, 0), (0.3, 0)]))
    rewards, infos, terminated, _ = rollout(env)
    assert rewards == [0.0, 0.0, 1.0]
    assert terminated and infos[-1]["episodic_reward"] == 1.0


def test_failure_gets_minus_the_final_distance():
    env = EpisodicReward(ScriptedGoalEnv([(3, 0), (3, 4), (1.5, 2.0)], fail_at=2))
    rewards, infos, terminated, _ = rollout(env)
    assert rewards == [0.0, pytest.approx(-2.5)]  # |(1.5, 2.0)| = 2.5
    assert terminated and not infos[-1]["success"]


def test_time_out_gets_minus_the_final_distance():
    positions = [(3.0, 0.0)] * 4 + [(0.0, 3.0)]
    env = EpisodicReward(gym.wrappers.TimeLimit(ScriptedGoalEnv(positions), max_episode_steps=4))
    rewards, infos, terminated, truncated = rollout(env)
    assert rewards == [0.0, 0.0, 0.0, pytest.approx(-3.0)]
    assert truncated and not terminated
    # the dense reward of the last step is the env's own: exp(-distance)
    assert infos[-1]["dense_reward"] == pytest.approx(np.exp(-3.0))


def test_reward_noise_is_uniform_on_the_last_step_only_and_seeded():
    positions = [(3.0, 0.0)] * 3 + [(0.0, 2.0)]

    def noisy_final_rewards(seed):
        env = EpisodicReward(
            gym.wrappers.TimeLimit(ScriptedGoalEnv(positions), max_episode_steps=3),
            reward_noise=0.5,
            seed=seed,
        )
        finals = []
        for _ in range(200):
            rewards, infos, _, _ = rollout(env)
            assert rewards[:-1] == [0.0, 0.0]
            assert infos[-1]["episodic_reward"] == pytest.approx(-2.0)  # the clean value stays in info
            finals.append(rewards[-1])
        return np.array(finals)

    finals = noisy_final_rewards(seed=3)
    assert finals.min() >= -2.5 and finals.max() <= -1.5
    assert finals.std() > 0.2  # U(-0.5, 0.5) has sd 0.29
    np.testing.assert_array_equal(finals, noisy_final_rewards(seed=3))
    with pytest.raises(UserInputError, match="^reward_noise: "):
        EpisodicReward(ScriptedGoalEnv(positions), reward_noise=-1.0)


def test_goal_observation_joins_state_and_goal():
    env = GoalObservation(EpisodicReward(ScriptedGoalEnv([(3, 1), (2, 1)], goal=(5.0, -1.0), fail_at=1)))
    observation, _ = env.reset()
    np.testing.assert_allclose(observation, [3, 1, 0, 0, 5, -1])
    assert observation.dtype == np.float32 and env.observation_space.shape == (6,)


def test_real_pointmaze_episodes_end_within_100_steps_with_the_episodic_reward():
    env = make_maze_env("umaze", seed=0)
    observation, _ = env.reset(seed=0)
    assert observation.shape == (6,)
    goals, starts = set(), set()
    for _ in range(3):
        starts.add(tuple(np.round(observation[:2], 4)))
        goals.add(tuple(np.round(observation[4:], 4)))
        for step in range(1, MAX_EPISODE_STEPS + 1):
            observation, reward, terminated, truncated, info = env.step(env.action_space.sample())
            if terminated or truncated:
                break
            assert reward == 0.0
        expected = 1.0 if info["success"] else -np.linalg.norm(observation[:2] - observation[4:])
        assert reward == pytest.approx(expected, abs=1e-5)
        assert terminated == info["success"] and (truncated == (step == MAX_EPISODE_STEPS) or terminated)
        observation, _ = env.reset()
    assert len(goals) == 3 and len(starts) == 3  # a new start and goal at every reset


def test_unknown_maze_names_the_option():
    with pytest.raises(UserInputError, match="^maze: "):
        make_maze_env("spiral")
