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


@pytest.mark.parametrize("noise", [2.0, 5.0, 10.0])
def test_the_noise_is_uniform_of_amplitude_n_before_the_rescaling(noise):
    """Returns of +-15 plus xi ~ U(-n, n) span about [-15 - n, 15 + n]; the min-max map onto
    [-15, 15] scales every xi by 30 / (30 + 2n). So each group's sd is 30 / (30 + 2n) * n / sqrt(3)
    and its largest move 30 * 2n / (30 + 2n) (7.5 at n = 5; 4.3 and 10 were n scaled by 0.5, 1.5)."""
    returns = np.repeat([15.0, -15.0], 500)
    noised = noisy_episodic_return(returns, noise, np.random.default_rng(3))
    scale = 30 / (30 + 2 * noise)
    for group in (slice(0, 500), slice(500, 1000)):
        moved = noised[group] - returns[group]
        assert moved.std() == pytest.approx(scale * noise / np.sqrt(3), rel=0.05)
        assert np.abs(moved).max() == pytest.approx(scale * 2 * noise, rel=0.01)


def test_rescale_hand_case():
    np.testing.assert_allclose(rescale_returns(np.array([0.0, 1.0, 2.0])), [-15, 0, 15])


def test_negative_noise_is_a_user_error():
    with pytest.raises(UserInputError, match="^noise: "):
        noisy_episodic_return(np.zeros(2), -1, np.random.default_rng(0))
