"""The hand-computed two-trajectory case shared by the estimator and bootstrap tests."""

import numpy as np
import pytest

from sepsis_rl.evaluation.estimators import OffPolicyTerms, StepLayout


@pytest.fixture
def two_trajectories() -> OffPolicyTerms:
    """A: 2 steps, r = [0, 15], ratios [2, 1], Q = [1, 2], V = [3, 4].  B: 1 step, r = [-15], ratio 0.5, Q = 5, V = 6."""
    layout = StepLayout.from_episode_ids(np.array([7, 7, 9]))
    return OffPolicyTerms.from_rows(
        layout,
        rewards=np.array([0.0, 15.0, -15.0]),
        pi_e=np.array([0.4, 0.3, 0.1]), pi_b=np.array([0.2, 0.3, 0.2]),
        q_logged=np.array([1.0, 2.0, 5.0]), v=np.array([3.0, 4.0, 6.0]),
    )


CLUSTER_ACTIONS = np.array([0, 6, 12, 24])  # the physician's action in each cluster


def cluster_of(states):
    """The cluster a state was drawn around (centres 10 apart, noise sd 1)."""
    return np.where(states.max(axis=1) < 5, 0, states.argmax(axis=1) + 1)


def logged_stays(n_stays, seed, deterministic_physician=False, fixed_length=None):
    """A small logged cohort: 3-d states around 4 cluster centres (one per stay), the physician's
    action a function of the cluster (or that with 20% random actions), terminal reward +-15 with
    death more likely in clusters 2 and 3. Returns LoggedSteps and the died flag per row."""
    from sepsis_rl.evaluation.off_policy import LoggedSteps

    rng = np.random.default_rng(seed)
    lengths = np.full(n_stays, fixed_length) if fixed_length else rng.integers(2, 9, size=n_stays)
    cluster = rng.integers(0, 4, size=n_stays)
    centres = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]], dtype=np.float32)
    row_cluster = np.repeat(cluster, lengths)
    states = (centres[row_cluster] + rng.normal(size=(len(row_cluster), 3))).astype(np.float32)
    actions = CLUSTER_ACTIONS[row_cluster]
    if not deterministic_physician:
        random_rows = rng.random(len(actions)) < 0.2
        actions = np.where(random_rows, rng.integers(0, 25, size=len(actions)), actions)
    died_stay = rng.random(n_stays) < np.array([0.1, 0.2, 0.5, 0.6])[cluster]
    done = np.zeros(len(actions), dtype=bool)
    done[np.cumsum(lengths) - 1] = True
    rewards = np.where(done, np.where(np.repeat(died_stay, lengths), -15.0, 15.0), 0.0)
    layout = StepLayout.from_episode_ids(np.repeat(np.arange(n_stays), lengths))
    return LoggedSteps(states, actions.astype(np.int64), rewards, done, layout), np.repeat(died_stay, lengths)
