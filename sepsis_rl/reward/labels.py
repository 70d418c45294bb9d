"""Global preference labels (eqs. 6-7) and the class weights of the preference loss (eq. 9)."""

from __future__ import annotations

import numpy as np

from sepsis_rl.errors import ParameterError

GOOD, NEUTRAL, BAD = 0, 1, 2
LABEL_NAMES = ("good", "neutral", "bad")


def normalised_return(
    episodic_return: np.ndarray, low: float | None = None, high: float | None = None
) -> np.ndarray:
    """eq. 6: z = (R_ep - min) / (max - min) over the trajectory space, clipped to [0, 1].

    `low`/`high` give the trajectory space's min and max (a replay buffer's, or the training
    set's for val/test); by default they are those of `episodic_return` itself. A space where
    every return is equal has no order: every z is 0.5 (all neutral).
    """
    episodic_return = np.asarray(episodic_return, dtype=np.float64)
    low = float(episodic_return.min()) if low is None else float(low)
    high = float(episodic_return.max()) if high is None else float(high)
    if high < low:
        raise ValueError(f"trajectory space: high {high} < low {low}")
    if high == low:
        return np.full(episodic_return.shape, 0.5)
    return np.clip((episodic_return - low) / (high - low), 0.0, 1.0)


def check_thresholds(eta1: float, eta2: float) -> None:
    if not 0.0 <= eta1 < eta2 <= 1.0:
        raise ParameterError(
            "eta1", f"{eta1} with eta2 {eta2}: need 0 <= eta1 < eta2 <= 1 (eta1 bounds bad, eta2 bounds good)"
        )


def preference_labels(
    episodic_return: np.ndarray,
    eta1: float = 0.3,
    eta2: float = 0.7,
    low: float | None = None,
    high: float | None = None,
) -> np.ndarray:
    """eq. 7: GOOD if z > eta2, NEUTRAL if eta1 <= z <= eta2, BAD if z < eta1 (int64)."""
    check_thresholds(eta1, eta2)
    z = normalised_return(episodic_return, low, high)
    labels = np.full(z.shape, NEUTRAL, dtype=np.int64)
    labels[z > eta2] = GOOD
    labels[z < eta1] = BAD
    return labels


def class_weights(labels: np.ndarray, scheme: str = "inverse") -> np.ndarray:
    """w(x) of eq. 9 for x in (GOOD, NEUTRAL, BAD); 0 for a label that no trajectory has.

    `inverse`: proportional to 1 / count, normalised to sum 1 (what the text intends).
    `paper`: softmax over the present labels of 1 / count, as eq. 9 prints it; with hundreds of
    trajectories per label every 1 / count is near 0, so these weights are nearly uniform.
    """
    counts = np.bincount(np.asarray(labels, dtype=np.int64), minlength=3).astype(np.float64)
    present = counts > 0
    inverse_count = np.zeros(3)
    inverse_count[present] = 1.0 / counts[present]
    weights = np.zeros(3)
    if scheme == "inverse":
        weights[present] = inverse_count[present] / inverse_count[present].sum()
    elif scheme == "paper":
        exponentials = np.exp(inverse_count[present] - inverse_count[present].max())
        weights[present] = exponentials / exponentials.sum()
    else:
        raise ParameterError("class_weights", f"{scheme!r}: use inverse or paper")
    return weights
