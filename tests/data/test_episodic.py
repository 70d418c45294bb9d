"""R_ep from the trajectory table: terminal or clipped hand-sum, and the seeded training noise."""

import numpy as np
import pandas as pd
import pytest

from sepsis_rl.data.episodic import episodic_column, episodic_return, training_return
from tests.reward.trajectory_fixture import trajectory_table


def test_hand_sum_is_clipped_to_the_terminal_rewards_range_and_terminal_is_the_last_reward():
    frame = pd.DataFrame(
        {
            "icustayid": [7, 7, 7, 3, 3, 5, 5],  # the stays' order in the table is kept
            "reward_terminal": [0.0, 0.0, 15.0, 0.0, -15.0, 0.0, 15.0],
            "reward_hand": [3.0, 4.0, 15.0, -1.0, -15.0, 2.0, 1.0],
        }
    )
    assert (episodic_column("terminal"), episodic_column("hand-sum")) == ("reward_terminal", "reward_hand")
    assert episodic_return(frame, "terminal").tolist() == [15.0, -15.0, 15.0]
    assert episodic_return(frame, "hand-sum").tolist() == [15.0, -15.0, 3.0]  # 22 and -16 clipped
    np.testing.assert_array_equal(training_return(frame, "hand-sum", 0.0, seed=4), [15.0, -15.0, 3.0])


def test_episodic_returns_terminal_hand_sum_and_noise():
    frame = trajectory_table(50, seed=0)
    terminal = episodic_return(frame, "terminal")
    assert set(terminal) == {-15.0, 15.0}
    hand_sum = episodic_return(frame, "hand-sum")
    assert np.abs(hand_sum).max() <= 15 and not np.allclose(hand_sum, terminal)
    noised = training_return(frame, "terminal", 3.0, seed=1)
    assert noised.min() == pytest.approx(-15) and noised.max() == pytest.approx(15)
    np.testing.assert_array_equal(noised, training_return(frame, "terminal", 3.0, seed=1))
    assert np.all(np.sign(noised) == np.sign(terminal))  # noise 3 cannot flip a +-15 return
