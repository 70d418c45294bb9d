"""Checkpoint selection: which step each selector keeps, and the WIS score against a given pi_b."""

import numpy as np
import pytest

from sepsis_rl.data.views import LoggedSteps, StepLayout
from sepsis_rl.evaluation.selection import CheckpointScore, ValidationScorer, best_checkpoint


def test_selection_prunes_with_wis_then_ranks_by_fqe():
    scores = [
        CheckpointScore(10, wis=9.0, wis_ess=3.0, fqe=1.0),
        CheckpointScore(20, wis=2.0, wis_ess=3.0, fqe=8.0),
        CheckpointScore(30, wis=float("nan"), wis_ess=0.0, fqe=9.0),
        CheckpointScore(40, wis=6.0, wis_ess=2.0, fqe=4.0),
    ]
    # 20 and 30 pruned (WIS below the physicians' 5.0, or none), then 40 beats 10 on FQE
    assert best_checkpoint("wis-fqe", scores, physician_value=5.0).step == 40
    assert best_checkpoint("wis-fqe", scores, physician_value=50.0).step == 30  # all pruned: FQE alone
    assert best_checkpoint("fqe", scores, physician_value=5.0).step == 30
    assert best_checkpoint("wis", scores, physician_value=5.0).step == 10


class AlwaysFirstAction:
    n_actions = 2

    def greedy_action(self, states: np.ndarray) -> np.ndarray:
        return np.zeros(len(states), dtype=np.int64)


def test_wis_is_scored_against_the_behaviour_probabilities_given():
    # two one-step stays: action 0 with reward 1, action 1 with reward 3
    val = LoggedSteps(
        states=np.zeros((2, 3), dtype=np.float32),
        actions=np.array([0, 1]),
        rewards=np.array([1.0, 3.0]),
        done=np.array([True, True]),
        layout=StepLayout.from_episode_ids(np.array([7, 8])),
    )
    scorer = ValidationScorer("wis", val, val, behaviour_val=np.array([[0.5, 0.5], [0.25, 0.75]]))
    assert scorer.physician_value_ == pytest.approx(2.0)  # the logged stays' mean return
    score = scorer.score(AlwaysFirstAction(), step=5)
    # weights pi_e / pi_b = (1 / 0.5, 0 / 0.75) = (2, 0): WIS = (2 * 1 + 0 * 3) / 2, ESS = 2^2 / 2^2
    assert (score.step, score.wis, score.wis_ess, score.fqe) == (
        5,
        pytest.approx(1.0),
        pytest.approx(1.0),
        None,
    )
