"""Support constraints, target clipping and the cluster memory, on hand-made cases."""

import numpy as np
import pandas as pd
import pytest
import torch

from sepsis_rl.data.table import validate_trajectories
from sepsis_rl.data.views import transitions_from_table
from sepsis_rl.policy.cql import CQL, CQLConfig
from sepsis_rl.policy.d3qn import D3QN, D3QNConfig, double_dqn_target
from sepsis_rl.policy.d3qn_ec import D3QNEC, D3QNECConfig, cluster_memory_values, n_step_returns
from sepsis_rl.policy.fqi_rf import FittedQIterationForest, FQIForestConfig
from sepsis_rl.policy.support import allowed_from_counts, restrict
from sepsis_rl.policy.tabular_q import TabularQ, TabularQConfig

from .conftest import cohort_table

PHYSICIAN_ACTIONS = {6, 18}


def test_allowed_from_counts_by_hand():
    counts = np.array([[10, 4, 2, 0], [0, 0, 0, 0]])
    # ratios to the max 1, 0.4, 0.2, 0: the 0.3 threshold keeps two; a never-seen action is never
    # allowed, and a row with no counts at all allows everything
    assert allowed_from_counts(counts, 0.3).tolist() == [[True, True, False, False], [True] * 4]
    assert allowed_from_counts(counts, 0.0).tolist() == [[True, True, True, False], [True] * 4]
    assert restrict(np.array([[1.0, 2.0]]), np.array([[True, False]])).tolist() == [[1.0, -np.inf]]


def two_action_table():
    """Physicians only give 6 (s_0 > 0) or 18; survival is unrelated to the action, so an
    unconstrained Q-network has no data to stop it from preferring any of the 23 other actions."""
    table = cohort_table(n_stays=150)
    table["action"] = np.where(table["s_0"] > 0, 6, 18)
    return table


@pytest.mark.parametrize(
    "cls, config",
    [
        (D3QN, D3QNConfig(steps=200, learning_rate=1e-3, log_every=100, support_threshold=0.3)),
        (
            D3QNEC,
            D3QNECConfig(steps=200, learning_rate=1e-3, log_every=100, support_threshold=0.3, n_clusters=10),
        ),
        (CQL, CQLConfig(steps=200, learning_rate=1e-3, log_every=100, support_threshold=0.3)),
        (TabularQ, TabularQConfig(n_clusters=10, support_threshold=0.3)),
        (
            FittedQIterationForest,
            FQIForestConfig(n_trees=5, iterations=2, support_threshold=0.3, n_clusters=10),
        ),
    ],
)
def test_a_support_constrained_policy_never_picks_an_unsupported_action(cls, config):
    transitions = transitions_from_table(
        validate_trajectories(two_action_table(), "table", ["reward_terminal"]), "terminal"
    )
    policy = cls(config, seeds=[0]).fit(transitions)
    probe = np.random.default_rng(1).normal(size=(300, 4)).astype(np.float32)
    assert set(policy.greedy_action(probe).tolist()) <= PHYSICIAN_ACTIONS
    probabilities = policy.action_probabilities(probe)
    assert probabilities[:, [a for a in range(25) if a not in PHYSICIAN_ACTIONS]].max() < 1e-6
    np.testing.assert_allclose(probabilities.sum(axis=1), 1.0)


def test_support_off_lets_the_greedy_action_leave_the_data():
    """The same data without the constraint: the network's max lands on actions nobody took."""
    transitions = transitions_from_table(
        validate_trajectories(two_action_table(), "table", ["reward_terminal"]), "terminal"
    )
    policy = D3QN(
        D3QNConfig(steps=200, learning_rate=1e-3, log_every=100, support_threshold=0.0), seeds=[0]
    ).fit(transitions)
    probe = np.random.default_rng(1).normal(size=(300, 4)).astype(np.float32)
    assert not set(policy.greedy_action(probe).tolist()) <= PHYSICIAN_ACTIONS
    assert policy.allowed_actions(probe) is None


def test_target_keeps_to_allowed_actions_and_clips_to_the_bound():
    rewards, dones = torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0])
    next_online = torch.tensor([[5.0, 1.0, 3.0], [0.0, 9.0, 0.0]])
    next_target = torch.tensor([[40.0, 2.0, -30.0], [7.0, 7.0, 7.0]])
    # a* = argmax online = 0 -> 40, clipped to 20: y = 1 + 0.9 * 20; the done row is r alone
    clipped = double_dqn_target(rewards, dones, next_online, next_target, 0.9, bound=20.0)
    assert torch.allclose(clipped, torch.tensor([1.0 + 0.9 * 20.0, 0.0]))
    unclipped = double_dqn_target(rewards, dones, next_online, next_target, 0.9)
    assert torch.allclose(unclipped, torch.tensor([1.0 + 0.9 * 40.0, 0.0]))
    # action 0 not allowed: a* = 2 (online 3.0) -> -30, clipped to -20
    allowed = torch.tensor([[False, True, True], [True, True, True]])
    restricted = double_dqn_target(rewards, dones, next_online, next_target, 0.9, allowed=allowed, bound=20.0)
    assert torch.allclose(restricted, torch.tensor([1.0 - 0.9 * 20.0, 0.0]))


def memory_table():
    """Stay 0: three steps with rewards 1, 2, 4 (gamma 0.5); stays 1 and 2: one step each, the
    same state far from stay 0's, the same action, returns -15 and +15."""
    return pd.DataFrame(
        {
            "icustayid": [0, 0, 0, 1, 2],
            "step": [0, 1, 2, 0, 0],
            "s_a": [0.0, 0.1, 0.2, 50.0, 50.0],
            "action": [1, 1, 1, 3, 3],
            "done": [False, False, True, True, True],
            "reward_terminal": [1.0, 2.0, 4.0, -15.0, 15.0],
        }
    )


def test_n_step_returns_are_cut_at_the_end_of_the_stay():
    transitions = transitions_from_table(
        validate_trajectories(memory_table(), "table", ["reward_terminal"]), "terminal"
    )
    two_step = n_step_returns(transitions, 0.5, 2)
    assert two_step.tolist() == [1.0 + 0.5 * 2.0, 2.0 + 0.5 * 4.0, 4.0, -15.0, 15.0]


def test_cluster_memory_is_the_mean_n_step_return_of_the_same_cluster_and_action():
    transitions = transitions_from_table(
        validate_trajectories(memory_table(), "table", ["reward_terminal"]), "terminal"
    )
    memory = cluster_memory_values(transitions, 0.5, n_clusters=2, n_steps=2, seed=0, n_actions=4)
    stay_zero = np.mean([2.0, 4.0, 4.0])  # one cluster, one action: the mean of its three 2-step returns
    # the lucky and the unlucky stay share (cluster, action): the mean 0, not the best (+15)
    assert memory.tolist() == pytest.approx([stay_zero] * 3 + [0.0, 0.0])


def test_knn_max_memory_is_still_available():
    transitions = transitions_from_table(
        validate_trajectories(memory_table(), "table", ["reward_terminal"]), "terminal"
    )
    policy = D3QNEC(D3QNECConfig(steps=5, log_every=5, memory="knn-max", n_neighbors=2), seeds=[0])
    policy.fit(transitions, 4)
    assert policy.memory_.tolist()[3:] == [15.0, 15.0]  # the best return of the two neighbours
