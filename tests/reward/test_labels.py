import numpy as np
import pytest

from sepsis_rl.errors import UserInputError
from sepsis_rl.reward.labels import BAD, GOOD, NEUTRAL, class_weights, normalised_return, preference_labels


def test_labels_hand_case_with_thresholds_inclusive_for_neutral():
    episodic_return = np.array([-15.0, -6.0, 0.0, 6.0, 15.0, -7.0, 7.0])
    # z = 0, 0.3, 0.5, 0.7, 1, 0.2667, 0.7333
    assert normalised_return(episodic_return) == pytest.approx([0, 0.3, 0.5, 0.7, 1, 8 / 30, 22 / 30])
    assert preference_labels(episodic_return).tolist() == [BAD, NEUTRAL, NEUTRAL, NEUTRAL, GOOD, BAD, GOOD]


def test_labels_against_a_given_trajectory_space_clip_outside_values():
    labels = preference_labels(np.array([0.0, 20.0, -20.0]), low=-10.0, high=10.0)
    assert labels.tolist() == [NEUTRAL, GOOD, BAD]


def test_labels_of_a_space_with_one_return_are_neutral():
    assert preference_labels(np.array([3.0, 3.0])).tolist() == [NEUTRAL, NEUTRAL]


@pytest.mark.parametrize("eta1, eta2", [(0.7, 0.3), (0.5, 0.5), (-0.1, 0.5)])
def test_unordered_thresholds_are_a_user_error(eta1, eta2):
    with pytest.raises(UserInputError, match="eta1"):
        preference_labels(np.array([0.0, 1.0]), eta1, eta2)


def test_inverse_class_weights_hand_case():
    # counts good 2, neutral 1, bad 1 -> 1/count = 0.5, 1, 1 -> / 2.5
    assert class_weights(np.array([GOOD, GOOD, NEUTRAL, BAD])) == pytest.approx([0.2, 0.4, 0.4])


def test_paper_class_weights_are_the_softmax_of_inverse_counts():
    e_half, e_one = np.exp(0.5), np.exp(1.0)
    expected = np.array([e_half, e_one, e_one]) / (e_half + 2 * e_one)
    assert class_weights(np.array([GOOD, GOOD, NEUTRAL, BAD]), "paper") == pytest.approx(expected)


def test_absent_label_gets_zero_weight_in_both_schemes():
    labels = np.array([GOOD, GOOD, BAD])
    assert class_weights(labels) == pytest.approx([1 / 3, 0, 2 / 3])
    e_half, e_one = np.exp(0.5), np.exp(1.0)
    assert class_weights(labels, "paper") == pytest.approx(
        [e_half / (e_half + e_one), 0, e_one / (e_half + e_one)]
    )


def test_paper_weights_are_nearly_uniform_at_real_counts():
    labels = np.repeat([GOOD, BAD], [12_000, 2_000])
    assert class_weights(labels, "paper") == pytest.approx([0.5, 0, 0.5], abs=1e-3)
    assert class_weights(labels) == pytest.approx([1 / 7, 0, 6 / 7])


def test_unknown_scheme_is_a_user_error():
    with pytest.raises(UserInputError, match="^class_weights: "):
        class_weights(np.array([GOOD]), "softmax")
