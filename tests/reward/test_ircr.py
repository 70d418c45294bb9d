import numpy as np

from sepsis_rl.reward.ircr import ircr_rewards, uniform_rewards


def test_ircr_gives_every_step_the_normalised_return():
    rewards = ircr_rewards(np.array([2, 3, 1]), np.array([-15.0, 15.0, 0.0]))
    np.testing.assert_allclose(rewards, [[0, 0, 0], [1, 1, 1], [0.5, 0, 0]])


def test_ircr_against_a_given_space():
    np.testing.assert_allclose(ircr_rewards(np.array([1]), np.array([5.0]), low=-15, high=15), [[2 / 3]])


def test_uniform_rewards_sum_back_to_the_return():
    rewards = uniform_rewards(np.array([2, 3]), np.array([-15.0, 15.0]))
    np.testing.assert_allclose(rewards, [[-7.5, -7.5, 0], [5, 5, 5]])
