"""Small hand-made data sets for the policy tests (mirrored by tests/pipelines for the run folder),
and the round trip of a checkpoint through a file."""

import io

import numpy as np
import pandas as pd
import pytest
import torch

from sepsis_rl.data.table import validate_trajectories
from sepsis_rl.data.views import transitions_from_table

GOOD_ACTION = 2  # the chain MDP: only this first action leads to the +15 state


def chain_table(n_episodes: int = 300, n_actions: int = 4, seed: int = 0) -> pd.DataFrame:
    """Two-step stays: from A=(1, 0), GOOD_ACTION leads to B=(0, 1) and then +15; any other action
    to C=(-1, 0) and then -15. Actions are uniform, so Q*(A, good) = 0.99 * 15, else -0.99 * 15."""
    rng = np.random.default_rng(seed)
    rows = []
    for stay in range(n_episodes):
        first = int(rng.integers(n_actions))
        good = first == GOOD_ACTION
        rows.append(
            dict(icustayid=stay, step=0, s_x=1.0, s_y=0.0, action=first, done=False, reward_terminal=0.0)
        )
        rows.append(
            dict(
                icustayid=stay,
                step=1,
                s_x=0.0 if good else -1.0,
                s_y=1.0 if good else 0.0,
                action=int(rng.integers(n_actions)),
                done=True,
                reward_terminal=15.0 if good else -15.0,
            )
        )
    return pd.DataFrame(rows)


def cohort_table(n_stays: int = 400, seed: int = 0, n_features: int = 4, length: int = 4) -> pd.DataFrame:
    """A small sepsis-like cohort with 25 actions: the right action is 6 when s_0 > 0, else 18.
    Physicians take it 60% of the time, else the other one or 0; survival (+15, else -15 at the
    last step) needs all steps but one right, so the credit for it is delayed."""
    rng = np.random.default_rng(seed)
    rows = []
    for stay in range(n_stays):
        right = 0
        for step in range(length):
            state = rng.normal(size=n_features).astype(np.float32)
            best = 6 if state[0] > 0 else 18
            action = best if rng.random() < 0.6 else int(rng.choice([0, 24 - best]))
            right += action == best
            done = step == length - 1
            survived = right >= length - 1
            rows.append(
                {
                    "icustayid": stay,
                    "step": step,
                    **{f"s_{k}": state[k] for k in range(n_features)},
                    "action": action,
                    "done": done,
                    "reward_terminal": (15.0 if survived else -15.0) if done else 0.0,
                    "best_action": best,
                }
            )
    return pd.DataFrame(rows)


@pytest.fixture
def chain_transitions():
    return transitions_from_table(
        validate_trajectories(chain_table(), "table", ["reward_terminal"]), "terminal"
    )


@pytest.fixture
def cohort():
    return cohort_table()


@pytest.fixture
def cohort_transitions(cohort):
    return transitions_from_table(validate_trajectories(cohort, "table", ["reward_terminal"]), "terminal")


def through_a_file(state: dict) -> dict:
    """What a checkpoint gives back after torch.save and torch.load(weights_only=True)."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)
