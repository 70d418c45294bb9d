"""Rewards of the trajectory table: the terminal outcome reward and the hand-designed shaping.

eq. 15 (appendix D.4, after Raghu et al. 2017):
    r_t = C0 * 1(SOFA_{t+1} = SOFA_t and SOFA_{t+1} > 0) + C1 * (SOFA_{t+1} - SOFA_t)
          + C2 * tanh(lactate_{t+1} - lactate_t)
The paper prints C1 = +0.125, which would reward a rising SOFA; Raghu et al. use C1 = -0.125 and so
do we: a rise in organ failure is penalised. The last step of a stay has no t+1; it gets no shaping,
only the terminal reward. SOFA and lactate are the step's raw values after clipping, carry-forward
and imputation (so a lactate that was not re-measured does not change).
"""

from __future__ import annotations

import numpy as np
import pydantic

from sepsis_rl.config import StrictConfig
from sepsis_rl.data.schema import TERMINAL_REWARD


class HandRewardConfig(StrictConfig):
    terminal: float = pydantic.Field(
        TERMINAL_REWARD, gt=0, description="+terminal at the last step of a survivor, -terminal of a death"
    )
    c0: float = pydantic.Field(-0.025, description="eq. 15 C0: per step whose SOFA stays the same and > 0")
    c1: float = pydantic.Field(
        -0.125, description="eq. 15 C1: on SOFA_{t+1} - SOFA_t (negative: a rise is penalised)"
    )
    c2: float = pydantic.Field(
        -2.0, description="eq. 15 C2: on tanh(lactate_{t+1} - lactate_t), lactate in mmol/L"
    )


def last_step_mask(stay_ids: np.ndarray) -> np.ndarray:
    """True on the last row of each stay (rows sorted by stay, then step)."""
    stay_ids = np.asarray(stay_ids)
    done = np.ones(len(stay_ids), dtype=bool)
    done[:-1] = stay_ids[1:] != stay_ids[:-1]
    return done


def terminal_reward(done: np.ndarray, died: np.ndarray, terminal: float = TERMINAL_REWARD) -> np.ndarray:
    """+terminal at the last step of a survivor, -terminal of a death, 0 before (NaN if unknown)."""
    died = np.asarray(died, dtype=np.float64)
    return np.where(done, terminal * (1 - 2 * died), 0.0)


def hand_shaping(
    stay_ids: np.ndarray, sofa: np.ndarray, lactate: np.ndarray, config: HandRewardConfig
) -> np.ndarray:
    """eq. 15 at every step t that has a step t+1 in the same stay, 0 at the last step."""
    sofa = np.asarray(sofa, dtype=np.float64)
    lactate = np.asarray(lactate, dtype=np.float64)
    has_next = ~last_step_mask(stay_ids)
    sofa_next = np.append(sofa[1:], np.nan)
    lactate_next = np.append(lactate[1:], np.nan)
    shaping = (
        config.c0 * ((sofa_next == sofa) & (sofa_next > 0))
        + config.c1 * (sofa_next - sofa)
        + config.c2 * np.tanh(lactate_next - lactate)
    )
    return np.where(has_next, shaping, 0.0)


def hand_reward(
    stay_ids: np.ndarray, sofa: np.ndarray, lactate: np.ndarray, died: np.ndarray, config: HandRewardConfig
) -> np.ndarray:
    """reward_hand: the eq. 15 shaping plus the terminal reward."""
    done = last_step_mask(stay_ids)
    return hand_shaping(stay_ids, sofa, lactate, config) + terminal_reward(done, died, config.terminal)
