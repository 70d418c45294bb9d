"""Return-redistribution baselines that need no model: IRCR and the uniform split R_ep / T."""

from __future__ import annotations

import numpy as np

from sepsis_rl.reward.labels import normalised_return


def _per_step(lengths: np.ndarray, per_trajectory: np.ndarray) -> np.ndarray:
    """[N,T] with each trajectory's value on its real steps and 0 on padding."""
    lengths = np.asarray(lengths)
    mask = np.arange(lengths.max())[None, :] < lengths[:, None]
    return np.where(mask, np.asarray(per_trajectory, dtype=np.float64)[:, None], 0.0)


def ircr_rewards(
    lengths: np.ndarray, episodic_return: np.ndarray, low: float | None = None, high: float | None = None
) -> np.ndarray:
    """IRCR (Gangwani et al., 2020): every step gets its trajectory's min-max normalised
    episodic return over the data set (eq. 6's z; `low`/`high` as there)."""
    return _per_step(lengths, normalised_return(episodic_return, low, high))


def uniform_rewards(lengths: np.ndarray, episodic_return: np.ndarray) -> np.ndarray:
    """Every step gets R_ep / T: the return spread evenly, summing back to R_ep."""
    return _per_step(lengths, np.asarray(episodic_return, dtype=np.float64) / np.asarray(lengths))
