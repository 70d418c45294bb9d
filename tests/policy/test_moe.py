"""moe: the kernel expert by hand, the gate at both extremes (exactly one expert's actions), the
threshold from the val states, and the mixture saved and loaded with both experts."""

import numpy as np
import pytest

from sepsis_rl.data.table import validate_trajectories
from sepsis_rl.data.views import transitions_from_table
from sepsis_rl.errors import ParameterError
from sepsis_rl.neighbours import NeighbourSearch
from sepsis_rl.policy.moe import KernelExpert, MoE, MoEConfig, gate_threshold, outcome_weights
from sepsis_rl.policy.registry import load_policy
from sepsis_rl.policy.support import restrict

from .conftest import cohort_table


def test_the_kernel_expert_weighs_each_neighbours_action_by_its_outcome():
    states = np.array([[0.0], [0.1], [0.2], [5.0]], dtype=np.float32)
    actions = np.array([3, 3, 7, 1])
    weights = np.array([0.0, 0.2, 1.0, 1.0])  # two poor outcomes with action 3, a good one with 7
    expert = KernelExpert(n_neighbors=3).fit(states, actions, weights)
    scores, distances = expert.scores(np.array([[0.05]], dtype=np.float32), n_actions=10)
    expected = np.zeros(10)
    expected[3], expected[7] = 0.2 / 3, 1.0 / 3
    assert np.allclose(scores[0], expected)
    assert distances[0] == pytest.approx(0.15, abs=1e-6)  # to the third nearest, 0.2
    assert np.argmax(scores[0]) == 7  # the most-taken action lost to the one whose patient did well


def test_kernels_of_the_same_data_search_each_query_once_and_share_read_only_answers(monkeypatch):
    rng = np.random.default_rng(0)
    states, actions = rng.normal(size=(50, 3)).astype(np.float32), rng.integers(0, 5, 50)
    weights = rng.uniform(size=50)
    searches = []
    nearest = NeighbourSearch.nearest
    monkeypatch.setattr(
        NeighbourSearch, "nearest", lambda self, q, k: searches.append(len(q)) or nearest(self, q, k)
    )
    queries = rng.normal(size=(7, 3)).astype(np.float32)
    first = KernelExpert(4).fit(states, actions, weights)  # as two seeds' policies load their kernels
    second = KernelExpert(4).fit(states.copy(), actions.copy(), weights.copy())
    scores, distances = first.scores(queries, 5)
    again, _ = second.scores(queries.copy(), 5)
    assert searches == [7] and np.array_equal(again, scores)
    with pytest.raises(ValueError, match="read-only"):
        again[0, 0] = 1.0
    # other queries, another k, other training data: each its own search, the same answer as alone
    first.scores(queries[:3], 5)
    KernelExpert(5).fit(states, actions, weights).scores(queries, 5)
    other = KernelExpert(4).fit(states, actions, weights[::-1].copy())
    other_scores, _ = other.scores(queries, 5)
    assert searches == [7, 3, 7, 7]
    assert np.allclose(other_scores, other._search(queries, 5)[0])
    assert not np.allclose(other_scores, scores)


def test_outcome_weights_rescale_the_returns_and_gate_threshold_reaches_both_ends():
    assert np.allclose(outcome_weights(np.array([-15.0, 0.0, 15.0])), [1e-3, 0.5 + 1e-3, 1 + 1e-3])
    distances = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert gate_threshold(distances, 0.0) == 0.0
    assert gate_threshold(distances, 1.0) == np.inf
    assert (distances < gate_threshold(distances, 0.6)).mean() == pytest.approx(0.6)


@pytest.fixture(scope="module")
def fitted_moe():
    def transitions(**options):
        table = validate_trajectories(cohort_table(**options), "table", ["reward_terminal"])
        return transitions_from_table(table, "terminal")

    train, val = transitions(), transitions(n_stays=100, seed=1)
    config = MoEConfig(steps=60, log_every=30, n_neighbors=25)
    return MoE(config, seeds=[0, 1]).fit(train, validation=val), val


def test_the_gate_at_both_extremes_gives_exactly_one_experts_actions(fitted_moe):
    learner, val = fitted_moe
    policy = learner.split()[0]
    states = val.states
    d3qn_actions = np.argmax(
        restrict(policy.expert_q_values(states), super(MoE, policy).allowed_actions(states)), axis=1
    )
    kernel_actions = np.argmax(policy.kernel_.scores(states, policy.n_actions)[0], axis=1)
    assert not np.array_equal(d3qn_actions, kernel_actions)  # else the test could not tell them apart
    policy.threshold_ = 0.0  # no distance is below 0: the d3qn expert everywhere
    assert np.array_equal(policy.greedy_action(states), d3qn_actions)
    policy.threshold_ = np.inf  # every distance is below inf: the kernel expert everywhere
    assert np.array_equal(policy.greedy_action(states), kernel_actions)


def test_the_threshold_sends_the_kernel_share_of_val_to_the_kernel(fitted_moe):
    learner, val = fitted_moe
    summary = learner.validation_[0]
    assert summary["val_kernel_share"] == pytest.approx(0.5, abs=0.01)
    _, distances = learner.kernel_.scores(val.states, learner.n_actions)
    assert summary["gate_threshold"] == pytest.approx(np.quantile(distances, 0.5))


def test_a_saved_moe_loads_with_both_experts_and_acts_the_same(fitted_moe, tmp_path):
    learner, val = fitted_moe
    for policy in learner.split():
        loaded = load_policy(policy.save(tmp_path / f"s{policy.seed}"))
        assert loaded.q_values(val.states) is None  # the mixture has no Q of its own
        assert loaded.threshold_ == policy.threshold_
        assert np.array_equal(loaded.greedy_action(val.states), policy.greedy_action(val.states))
        assert np.array_equal(
            loaded.action_probabilities(val.states, 0.5), policy.action_probabilities(val.states, 0.5)
        )
        assert np.allclose(loaded.action_probabilities(val.states).sum(axis=1), 1.0)


def test_without_val_the_threshold_must_be_given(cohort_transitions):
    with pytest.raises(ParameterError, match="gate_threshold"):
        MoE(MoEConfig(steps=10, n_neighbors=5)).fit(cohort_transitions)
