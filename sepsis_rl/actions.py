"""The action space of the design: 5 IV-fluid bins x 5 vasopressor bins = 25 discrete actions.

Bin 0 of each drug is none given, bins 1-4 the quartiles of the non-zero doses of the training
split (`features/transform.py` fits them); action = 5 * iv_bin + vaso_bin.
"""

from __future__ import annotations

import numpy as np

N_BINS = 5  # dose bins per drug
N_ACTIONS = N_BINS * N_BINS


def action_of(iv_bin: np.ndarray, vaso_bin: np.ndarray) -> np.ndarray:
    """The action index of each (iv_bin, vaso_bin) pair."""
    return N_BINS * np.asarray(iv_bin) + np.asarray(vaso_bin)


def bins_of(action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(iv_bin, vaso_bin) of each action index."""
    action = np.asarray(action)
    return action // N_BINS, action % N_BINS
