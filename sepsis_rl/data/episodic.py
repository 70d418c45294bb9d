"""R_ep, the episodic return the reward models are fit to explain, read from a trajectory table:
a stay's terminal reward (`terminal`), or the sum of its hand-designed rewards clipped to the
terminal reward's range (`hand-sum`); on the training stays, with the seeded noise of Table 1.
fit-reward and relabel both compute it here, so the returns relabel writes are those the models
were fit on.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from sepsis_rl.data.schema import STAY_COLUMN, TERMINAL_REWARD, reward_column
from sepsis_rl.reward.noise import noisy_episodic_return

RETURN_BOUND = TERMINAL_REWARD  # hand-sum returns are clipped to the terminal reward's range


def episodic_column(episodic: str) -> str:
    """The column R_ep is summed from."""
    return reward_column("hand" if episodic == "hand-sum" else "terminal")


def episodic_return(frame: pd.DataFrame, episodic: str) -> np.ndarray:
    """R_ep per stay, in the stays' order in the table."""
    per_stay = frame.groupby(STAY_COLUMN, sort=False)[episodic_column(episodic)].sum().to_numpy(np.float64)
    return np.clip(per_stay, -RETURN_BOUND, RETURN_BOUND) if episodic == "hand-sum" else per_stay


def training_return(frame: pd.DataFrame, episodic: str, noise: float, seed: int) -> np.ndarray:
    """R_ep of the training stays with the seeded noise: what every reward method is fit on."""
    rng = np.random.default_rng(seed)
    return noisy_episodic_return(episodic_return(frame, episodic), noise, rng, -RETURN_BOUND, RETURN_BOUND)
