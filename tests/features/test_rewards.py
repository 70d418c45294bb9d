import numpy as np
import pytest

from sepsis_rl.features.rewards import HandRewardConfig, hand_reward, last_step_mask, terminal_reward


def test_terminal_reward_only_at_the_last_step():
    stays = np.array([1, 1, 1, 2, 2])
    died = np.array([1, 1, 1, 0, 0])
    done = last_step_mask(stays)
    assert done.tolist() == [False, False, True, False, True]
    assert terminal_reward(done, died).tolist() == [0, 0, -15, 0, 15]


def test_hand_reward_is_eq_15_with_the_raghu_signs_plus_the_terminal_reward():
    stays = np.array([1, 1, 1, 2])
    sofa = np.array([2, 2, 5, 0])
    lactate = np.array([3.0, 2.0, 2.5, 1.0])
    reward = hand_reward(stays, sofa, lactate, np.array([1, 1, 1, 0]), HandRewardConfig())
    expected = [
        -0.025 * 1 - 0.125 * 0 - 2 * np.tanh(-1.0),  # SOFA unchanged and > 0, lactate falls by 1
        -0.025 * 0 - 0.125 * 3 - 2 * np.tanh(0.5),  # SOFA rises by 3: penalised
        -15.0,  # last step of a death: no t+1, terminal only
        15.0,
    ]
    assert reward == pytest.approx(expected)
    assert reward[1] < 0  # C1 < 0: a rising SOFA is never rewarded


def test_constants_are_configurable():
    config = HandRewardConfig(c0=0, c1=-1, c2=0, terminal=1)
    reward = hand_reward(np.array([1, 1]), np.array([0, 4]), np.array([1.0, 1.0]), np.array([0, 0]), config)
    assert reward.tolist() == [-4.0, 1.0]
