"""The seed ensemble on hand-made members: mean Q, majority support, greedy over what is allowed."""

import numpy as np

from sepsis_rl.policy.ensemble import SeedEnsemble


class FixedPolicy:
    """The same Q-values and allowed actions for every state."""

    n_actions = 3

    def __init__(self, q: list[float], allowed: list[bool] | None) -> None:
        self.q, self.allowed = np.array([q]), None if allowed is None else np.array([allowed])

    def q_values(self, states: np.ndarray) -> np.ndarray:
        return np.repeat(self.q, len(states), axis=0)

    def allowed_actions(self, states: np.ndarray) -> np.ndarray | None:
        return None if self.allowed is None else np.repeat(self.allowed, len(states), axis=0)


STATES = np.zeros((2, 4), dtype=np.float32)


def test_q_is_the_mean_and_an_action_needs_a_majority_of_the_seeds():
    ensemble = SeedEnsemble(
        [
            FixedPolicy([1.0, 2.0, 9.0], [True, False, False]),
            FixedPolicy([3.0, 2.0, 0.0], [True, True, False]),
            FixedPolicy([2.0, 5.0, 0.0], [False, True, True]),
        ]
    )
    np.testing.assert_allclose(ensemble.q_values(STATES), [[2.0, 3.0, 3.0]] * 2)
    # votes (2, 2, 1) of 3: the third action, with the top mean Q, lacks a majority
    assert ensemble.allowed_actions(STATES).tolist() == [[True, True, False]] * 2
    assert ensemble.greedy_action(STATES).tolist() == [1, 1]
    probabilities = ensemble.action_probabilities(STATES)
    np.testing.assert_allclose(probabilities[0], [1 / (1 + np.e), np.e / (1 + np.e), 0.0])


def test_without_a_majority_any_seeds_action_is_allowed_and_one_unconstrained_seed_lifts_the_mask():
    split = SeedEnsemble(
        [
            FixedPolicy([0.0, 1.0, 2.0], [True, False, False]),
            FixedPolicy([0.0, 1.0, 2.0], [False, True, False]),
        ]
    )
    assert split.allowed_actions(STATES).tolist() == [[True, True, False]] * 2
    assert split.greedy_action(STATES).tolist() == [1, 1]
    free = SeedEnsemble(
        [FixedPolicy([0.0, 1.0, 2.0], [True, False, False]), FixedPolicy([0.0, 1.0, 2.0], None)]
    )
    assert free.allowed_actions(STATES) is None
    assert free.greedy_action(STATES).tolist() == [2, 2]
