"""The paper's protocol on hand-computed cases: its pi_b, and WDR with each stay clipped."""

import numpy as np
import pytest

from sepsis_rl.data.views import LoggedSteps, StepLayout
from sepsis_rl.evaluation.paper_protocol import paper_behaviour, paper_wdr


def test_pi_b_is_the_share_of_300_neighbours_with_none_read_as_a_thousandth():
    np.testing.assert_allclose(paper_behaviour(np.array([0, 30, 300])), [0.001, 0.1, 1.0])


class ZeroQ:
    """Q = 0 for all 25 actions, so softmax(Q) is uniform and the model term of WDR vanishes."""

    n_actions = 25

    def q_values(self, states: np.ndarray) -> np.ndarray:
        return np.zeros((len(states), self.n_actions))

    def action_probabilities(self, states: np.ndarray, temperature: float = 1.0) -> np.ndarray:
        return np.full((len(states), self.n_actions), 1 / self.n_actions)

    def greedy_action(self, states: np.ndarray) -> np.ndarray:
        return np.zeros(len(states), dtype=np.int64)


def test_wdr_clips_each_stay_to_the_reward_bound():
    # three one-step stays with the same pi_b: equal weights, so each stay's value is its reward
    test = LoggedSteps(
        states=np.zeros((3, 2), dtype=np.float32),
        actions=np.array([0, 1, 2]),
        rewards=np.array([30.0, -15.0, 3.0]),
        done=np.ones(3, dtype=bool),
        layout=StepLayout.from_episode_ids(np.array([1, 2, 3])),
    )
    pi_b = paper_behaviour(np.array([60, 60, 60]))
    # clipped to (15, -15, 3): their mean; unclipped it would be 6
    assert paper_wdr(ZeroQ(), test, test, pi_b) == pytest.approx(1.0)
