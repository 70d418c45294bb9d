import numpy as np

from sepsis_rl.data.views import Transitions
from sepsis_rl.policy.registry import load_policy
from sepsis_rl.policy.tabular_q import TabularQ, TabularQConfig, value_iteration

from .conftest import GOOD_ACTION, through_a_file


def test_value_iteration_solves_a_hand_mdp():
    """Cluster 0 --a0--> cluster 1 (r 0) then a1 ends with +10; 0 --a1--> ends with +1 at once."""
    clusters = np.array([0, 1, 0])
    actions = np.array([0, 1, 1])
    rewards = np.array([0.0, 10.0, 1.0])
    next_clusters = np.array([1, 1, 0])
    dones = np.array([0.0, 1.0, 1.0])
    q, _ = value_iteration(clusters, actions, rewards, next_clusters, dones, 2, 2, 0.9, 1e-9, 100)
    assert q[0, 0] == 9.0 and q[0, 1] == 1.0 and q[1, 1] == 10.0
    assert np.isnan(q[1, 0])  # never seen


def test_tabular_q_on_the_chain(chain_transitions, tmp_path):
    policy = TabularQ(TabularQConfig(n_clusters=3)).fit(chain_transitions, n_actions=4)
    states = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]], dtype=np.float32)
    q = policy.q_values(states)
    np.testing.assert_allclose(q[0, GOOD_ACTION], 0.99 * 15)
    np.testing.assert_allclose(q[:, 0][1:], [15.0, -15.0])
    assert policy.greedy_action(states[:1])[0] == GOOD_ACTION
    np.testing.assert_array_equal(load_policy(policy.save(tmp_path / "tq")).q_values(states), q)


def test_unseen_actions_rank_last():
    states = np.array([[0.0], [0.0], [1.0]], dtype=np.float32)
    transitions = Transitions(
        states,
        np.array([0, 1, 0]),
        np.array([-5.0, -3.0, 2.0], np.float32),
        states,
        np.ones(3, np.float32),
        np.arange(3),
    )
    policy = TabularQ(TabularQConfig(n_clusters=2)).fit(transitions, n_actions=3)
    q = policy.q_values(states)
    assert q[0].tolist() == [-5.0, -3.0, -6.0]  # action 2 never taken: lowest Q - 1


def test_resume_skips_k_means_and_ends_with_the_uninterrupted_table(cohort_transitions):
    config = TabularQConfig(n_clusters=20)
    checkpoints = []
    uninterrupted = TabularQ(config, seeds=[1]).fit(cohort_transitions, on_checkpoint=checkpoints.append)
    assert len(checkpoints) == 1 and checkpoints[0]["centres"].shape == (20, 4)

    def k_means_again(*args, **kwargs):
        raise AssertionError("a resumed fit ran k-means again")

    resumed = TabularQ(config, seeds=[1], clustering=k_means_again).fit(
        cohort_transitions, resume_from=through_a_file(checkpoints[0])
    )
    assert np.array_equal(resumed.centres_, uninterrupted.centres_)
    assert np.array_equal(resumed.q_table_, uninterrupted.q_table_)
    assert resumed.curve_ == uninterrupted.curve_
