"""The KNN physician policy: counts among the k nearest training states, the floor, the Policy protocol."""

import numpy as np
import pytest

from sepsis_rl.evaluation.behaviour import KNNBehaviourConfig, KNNBehaviourPolicy
from sepsis_rl.errors import UserInputError
from sepsis_rl.policy.base import Policy


def test_probabilities_by_hand_with_floor():
    # training states on a line; the 4 nearest to 0.1 are 0, 0.2, -0.3, 0.5 with actions 1, 1, 2, 3
    states = np.array([[0.0], [0.2], [-0.3], [0.5], [5.0], [6.0]])
    actions = np.array([1, 1, 2, 3, 24, 24])
    policy = KNNBehaviourPolicy(KNNBehaviourConfig(n_neighbors=4, probability_floor=0.01)).fit(states, actions)
    assert policy.action_counts(np.array([[0.1]]))[0, [1, 2, 3]].tolist() == [2, 1, 1]
    probabilities = policy.action_probabilities(np.array([[0.1]]))[0]
    total = 0.5 + 0.25 + 0.25 + 22 * 0.01  # 22 actions no neighbour took are raised to the floor
    assert probabilities[1] == pytest.approx(0.5 / total)
    assert probabilities[0] == pytest.approx(0.01 / total)
    assert probabilities.sum() == pytest.approx(1.0)
    assert policy.greedy_action(np.array([[0.1], [5.5]])).tolist() == [1, 24]
    assert isinstance(policy, Policy) and policy.q_values(states) is None


def test_query_blocks_do_not_change_the_result():
    rng = np.random.default_rng(0)
    states, actions = rng.normal(size=(500, 3)), rng.integers(0, 25, size=500)
    queries = rng.normal(size=(77, 3))
    whole = KNNBehaviourPolicy(KNNBehaviourConfig(n_neighbors=30)).fit(states, actions)
    blocked = KNNBehaviourPolicy(KNNBehaviourConfig(n_neighbors=30, query_block=10)).fit(states, actions)
    assert np.array_equal(whole.action_counts(queries), blocked.action_counts(queries))
    assert np.all(whole.action_counts(queries).sum(axis=1) == 30)


def test_fewer_training_states_than_k_is_an_error():
    with pytest.raises(UserInputError, match="n_neighbors: k = 300 is more than the 10 training states"):
        KNNBehaviourPolicy().fit(np.zeros((10, 2)), np.zeros(10))
