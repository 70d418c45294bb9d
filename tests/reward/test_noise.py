import numpy as np
import pytest

from sepsis_rl.errors import UserInputError
from sepsis_rl.reward.noise import noisy_episodic_return, rescale_returns


def test_zero_noise_leaves_returns_unchanged():
    returns = np.array([15.0, -15.0, 15.0])
    np.testing.assert_array_equal(noisy_episodic_return(returns, 0, np.random.default_rng(0)), returns)


def test_noise_is_seeded_bounded_and_rescaled_to_the_paper_range():
    returns = np.repeat([15.0, -15.0], 500)
    noised = noisy_episodic_return(returns, 5, np.random.default_rng(3))
    np.testing.assert_array_equal(noised, noisy_episodic_return(returns, 5, np.random.default_rng(3)))
    assert noised.min() == pytest.approx(-15) and noised.max() == pytest.approx(15)
    # before rescaling the noised returns span about [-20, 20]: each moved by at most 5 * 30/40
    assert np.abs(noised - returns).max() <= 30 * 5 / 40 + 30 * 10 / 40 + 1e-9
    assert not np.allclose(noised[:500], 15)


def test_rescale_hand_case():
    np.testing.assert_allclose(rescale_returns(np.array([0.0, 1.0, 2.0])), [-15, 0, 15])


def test_negative_noise_is_a_user_error():
    with pytest.raises(UserInputError, match="^noise: "):
        noisy_episodic_return(np.zeros(2), -1, np.random.default_rng(0))
