"""Noised episodic returns (section 5, Table 1): R'_ep = R_ep + xi, xi ~ Uniform(-n, n), rescaled."""

from __future__ import annotations

import numpy as np

from sepsis_rl.errors import ParameterError


def rescale_returns(episodic_return: np.ndarray, low: float = -15.0, high: float = 15.0) -> np.ndarray:
    """Min-max map the returns onto [low, high] (equal returns map to the middle)."""
    episodic_return = np.asarray(episodic_return, dtype=np.float64)
    spread = episodic_return.max() - episodic_return.min()
    if spread == 0:
        return np.full(episodic_return.shape, (low + high) / 2)
    return low + (high - low) * (episodic_return - episodic_return.min()) / spread


def noisy_episodic_return(
    episodic_return: np.ndarray,
    noise: float,
    rng: np.random.Generator,
    low: float = -15.0,
    high: float = 15.0,
) -> np.ndarray:
    """One xi ~ Uniform(-noise, noise) per trajectory, then rescaled to [low, high] as the paper
    does for training. `noise == 0` returns the returns unchanged (no rescaling)."""
    if noise < 0:
        raise ParameterError("noise", f"must be >= 0, got {noise}")
    episodic_return = np.asarray(episodic_return, dtype=np.float64)
    if noise == 0:
        return episodic_return.copy()
    return rescale_returns(
        episodic_return + rng.uniform(-noise, noise, size=episodic_return.shape), low, high
    )
