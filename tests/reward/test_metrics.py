import numpy as np
import pytest

from sepsis_rl.reward.labels import BAD, GOOD, NEUTRAL
from sepsis_rl.reward.metrics import label_metrics

LABELS = np.array([GOOD, BAD, GOOD, BAD])
PROBABILITIES = np.array([[0.8, 0.1, 0.1], [0.4, 0.0, 0.6], [0.5, 0.25, 0.25], [0.6, 0.1, 0.3]])
TRAIN_LABELS = np.array([GOOD, GOOD, GOOD, BAD])  # frequencies 0.75, 0, 0.25: the majority is good


def test_every_metric_on_a_hand_case():
    metrics = label_metrics(LABELS, PROBABILITIES, TRAIN_LABELS)
    assert metrics["val_log_loss"] == pytest.approx(np.mean(-np.log([0.8, 0.6, 0.5, 0.3])))
    # sum_k (p_k - [y = k])^2 per stay: 0.06, 0.32, 0.375, 0.86
    assert metrics["val_brier"] == pytest.approx((0.06 + 0.32 + 0.375 + 0.86) / 4)
    # P(good) of the good stays 0.8, 0.5 against the bad ones' 0.4, 0.6: 3 of 4 pairs in order
    assert metrics["val_auc"] == pytest.approx(0.75)
    # predicted good, bad, good, good: F1 of good 2 / (2 + 0.5 * 1) = 0.8, of bad 1 / (1 + 0.5 * 1) = 2/3
    assert metrics["val_macro_f1"] == pytest.approx((0.8 + 2 / 3) / 2)
    assert metrics["val_accuracy"] == pytest.approx(0.75)
    assert metrics["majority_label"] == "good" and metrics["majority_accuracy"] == pytest.approx(0.5)
    assert metrics["majority_macro_f1"] == pytest.approx((2 / 3 + 0) / 2)
    assert metrics["majority_log_loss"] == pytest.approx(np.mean(-np.log([0.75, 0.25, 0.75, 0.25])))
    # good stays: 0.25^2 + 0 + 0.25^2, bad stays: 0.75^2 + 0 + 0.75^2
    assert metrics["majority_brier"] == pytest.approx((0.125 + 1.125) / 2)
    assert metrics["val_label_counts"] == {"good": 2, "neutral": 0, "bad": 2}
    assert metrics["beats_majority_log_loss"] and metrics["beats_majority_macro_f1"]


def test_a_perfect_model_scores_perfectly_and_beats_the_majority():
    perfect = np.eye(3)[LABELS]
    metrics = label_metrics(LABELS, perfect, TRAIN_LABELS)
    assert metrics["val_log_loss"] == pytest.approx(0, abs=1e-12)
    assert metrics["val_brier"] == 0 and metrics["val_auc"] == 1
    assert (
        metrics["val_macro_f1"] == 1
        and metrics["val_accuracy"] == 1
        and metrics["val_calibration_error"] == 0
    )
    assert metrics["beats_majority_log_loss"] and metrics["beats_majority_macro_f1"]


def test_the_training_frequencies_for_every_stay_are_the_majority_baseline_and_do_not_beat_it():
    constant = np.tile([0.75, 0.0, 0.25], (4, 1))
    metrics = label_metrics(LABELS, constant, TRAIN_LABELS)
    assert metrics["val_log_loss"] == metrics["majority_log_loss"]
    assert metrics["val_brier"] == metrics["majority_brier"]
    assert metrics["val_macro_f1"] == metrics["majority_macro_f1"] and metrics["val_auc"] == 0.5
    assert not metrics["beats_majority_log_loss"] and not metrics["beats_majority_macro_f1"]


def test_predicting_the_minority_for_every_stay_loses_to_the_majority_on_both():
    # the constant that the class-weighted val loss can select, as its tilt is the training's
    minority = np.tile([0.3, 0.0, 0.7], (4, 1))
    metrics = label_metrics(np.array([GOOD, GOOD, GOOD, BAD]), minority, TRAIN_LABELS)
    # all bad: F1 of bad 1 / (1 + 0.5 * 3) = 0.4, of good 0; all good: F1 of good 3 / (3 + 0.5 * 1) = 6/7
    assert metrics["val_macro_f1"] == pytest.approx(0.2) and metrics["majority_macro_f1"] == pytest.approx(
        3 / 7
    )
    assert metrics["val_log_loss"] == pytest.approx(np.mean(-np.log([0.3, 0.3, 0.3, 0.7])))
    assert not metrics["beats_majority_log_loss"] and not metrics["beats_majority_macro_f1"]


def test_auc_is_none_when_val_has_one_class():
    labels = np.array([GOOD, GOOD])
    metrics = label_metrics(labels, np.array([[0.9, 0.05, 0.05], [0.2, 0.3, 0.5]]), np.array([GOOD, NEUTRAL]))
    assert metrics["val_auc"] is None
    assert label_metrics(np.array([BAD, NEUTRAL]), PROBABILITIES[:2], TRAIN_LABELS)["val_auc"] is None


def test_float32_probabilities_that_sum_to_one_within_rounding_are_accepted_without_warning(recwarn):
    probabilities = (np.array([[1, 1, 1], [1, 2, 4]]) / np.array([[3], [7]])).astype(np.float32)
    metrics = label_metrics(np.array([GOOD, BAD]), probabilities, TRAIN_LABELS)
    assert metrics["val_log_loss"] == pytest.approx(np.mean(-np.log([1 / 3, 4 / 7])), rel=1e-6)
    assert not [warning for warning in recwarn if "sum to one" in str(warning.message)]
