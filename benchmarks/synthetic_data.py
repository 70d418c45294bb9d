"""The synthetic transitions the policy benchmarks train on: Gaussian states, stays of equal
length, a terminal +-15 (imported by the benchmark scripts beside it)."""

import numpy as np

from sepsis_rl.actions import N_ACTIONS
from sepsis_rl.data.views import Transitions


def synthetic_transitions(n_transitions: int, state_dim: int, stay_length: int, seed: int = 0) -> Transitions:
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(n_transitions, state_dim)).astype(np.float32)
    dones = (np.arange(n_transitions) % stay_length == stay_length - 1).astype(np.float32)
    rewards = (dones * rng.choice([-15.0, 15.0], n_transitions)).astype(np.float32)
    next_states = np.roll(states, -1, axis=0)
    next_states[dones > 0] = states[dones > 0]
    return Transitions(
        states,
        rng.integers(0, N_ACTIONS, n_transitions),
        rewards,
        next_states,
        dones,
        np.arange(n_transitions) // stay_length,
    )
