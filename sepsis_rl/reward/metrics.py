"""How well trajectory-label probabilities [N, 3] (eq. 8 on whole stays, columns good, neutral,
bad) predict the labels, beside the constant baselines a useful model must beat: always the
training majority label (accuracy, macro-F1) and always the training label frequencies (log-loss,
Brier). Every stay counts once: no class weights, so a model that favours the minority label more
than the data do pays for it here."""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn import metrics

from sepsis_rl.reward.labels import GOOD, LABEL_NAMES

ALL_LABELS = list(range(len(LABEL_NAMES)))


def log_loss(labels: np.ndarray, probabilities: np.ndarray) -> float:
    """Mean -log p_y over trajectories (probabilities clipped away from 0 by scikit-learn)."""
    return float(metrics.log_loss(labels, _rows_summing_to_one(probabilities), labels=ALL_LABELS))


def brier(labels: np.ndarray, probabilities: np.ndarray) -> float:
    """Multi-class Brier score: mean over trajectories of sum_k (p_k - [y = k])^2, in [0, 2]."""
    return float(
        metrics.brier_score_loss(
            labels, _rows_summing_to_one(probabilities), labels=ALL_LABELS, scale_by_half=False
        )
    )


def _rows_summing_to_one(probabilities: np.ndarray) -> np.ndarray:
    # float32 softmax means sum to 1 only within ~1e-7, outside scikit-learn's float64 tolerance
    probabilities = np.asarray(probabilities, dtype=np.float64)
    return probabilities / probabilities.sum(axis=1, keepdims=True)


def macro_f1(labels: np.ndarray, predicted: np.ndarray) -> float:
    """Macro-F1 over the labels that occur or are predicted (a label nobody has or predicts is no class here)."""
    present = sorted(set(labels.tolist()) | set(predicted.tolist()))
    return float(metrics.f1_score(labels, predicted, labels=present, average="macro", zero_division=0))


def good_auc(labels: np.ndarray, probabilities: np.ndarray) -> float | None:
    """ROC AUC of P(good) separating good from not-good trajectories; None when either is absent."""
    is_good = labels == GOOD
    if is_good.all() or not is_good.any():
        return None
    return float(metrics.roc_auc_score(is_good, probabilities[:, GOOD]))


def calibration_error(labels: np.ndarray, probabilities: np.ndarray) -> float:
    """Expected calibration error over 10 equal-width bins of the top probability."""
    confidence = probabilities.max(axis=1)
    correct = probabilities.argmax(axis=1) == labels
    bins = np.minimum((confidence * 10).astype(int), 9)
    return float(
        sum(
            np.mean(bins == b) * abs(correct[bins == b].mean() - confidence[bins == b].mean())
            for b in range(10)
            if (bins == b).any()
        )
    )


def label_metrics(labels: np.ndarray, probabilities: np.ndarray, train_labels: np.ndarray) -> dict[str, Any]:
    """Every metrics.json field of the preference model's val predictions and of the baselines fitted
    on `train_labels`, and whether the model beats them on log-loss and macro-F1 (strictly)."""
    labels = np.asarray(labels)
    frequencies = np.bincount(train_labels, minlength=len(ALL_LABELS)) / len(train_labels)
    majority = int(frequencies.argmax())
    constant = np.broadcast_to(frequencies, probabilities.shape)
    predicted = probabilities.argmax(axis=1)
    always_majority = np.full_like(labels, majority)
    scores = {
        "val_accuracy": float(np.mean(predicted == labels)),
        "val_macro_f1": macro_f1(labels, predicted),
        "val_log_loss": log_loss(labels, probabilities),
        "val_brier": brier(labels, probabilities),
        "val_auc": good_auc(labels, probabilities),
        "val_calibration_error": calibration_error(labels, probabilities),
        "majority_label": LABEL_NAMES[majority],
        "majority_accuracy": float(np.mean(labels == majority)),
        "majority_macro_f1": macro_f1(labels, always_majority),
        "majority_log_loss": log_loss(labels, constant),
        "majority_brier": brier(labels, constant),
        "val_label_counts": {name: int(np.sum(labels == i)) for i, name in enumerate(LABEL_NAMES)},
    }
    scores["beats_majority_log_loss"] = scores["val_log_loss"] < scores["majority_log_loss"]
    scores["beats_majority_macro_f1"] = scores["val_macro_f1"] > scores["majority_macro_f1"]
    return scores
