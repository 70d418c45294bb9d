"""The hand-computed two-trajectory case shared by the estimator and bootstrap tests."""

import numpy as np
import pytest

from sepsis_rl.data.views import StepLayout
from sepsis_rl.evaluation.estimators import OffPolicyTerms


@pytest.fixture
def two_trajectories() -> OffPolicyTerms:
    """A: 2 steps, r = [0, 15], ratios [2, 1], Q = [1, 2], V = [3, 4].  B: 1 step, r = [-15], ratio 0.5, Q = 5, V = 6."""
    layout = StepLayout.from_episode_ids(np.array([7, 7, 9]))
    return OffPolicyTerms.from_rows(
        layout,
        rewards=np.array([0.0, 15.0, -15.0]),
        pi_e=np.array([0.4, 0.3, 0.1]),
        pi_b=np.array([0.2, 0.3, 0.2]),
        q_logged=np.array([1.0, 2.0, 5.0]),
        v=np.array([3.0, 4.0, 6.0]),
    )
