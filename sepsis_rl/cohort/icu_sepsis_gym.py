"""`SepsisRL/ICU-Sepsis-v0`: the icu-sepsis package's own gymnasium environment
(`Sepsis/ICU-Sepsis-v2`) observed as a policy of this project reads it, so that a policy trained
on a `preprocess --source icu-sepsis` run (`load_policy`, what `recommend` acts with) can act in
the package's environment:

    env = gymnasium.make("SepsisRL/ICU-Sepsis-v0", observation_noise=0.0, history_steps=policy.history_steps)
    observation, info = env.reset(seed=0)
    action = int(policy.greedy_action(observation[None])[0])

The package's observation is the MDP state (an index of 716); here it is what preprocess writes
in the `s_*` columns for that state: its cluster centre in AI-Clinician's 47 features (`FEATURES`),
plus N(0, observation_noise^2) in each, drawn from the environment's own generator (seeded by
`reset(seed=...)`), as preprocess does with its `--observation-noise` (use the run's value: a
policy meets the observations it was trained on). With `history_steps` k > 0 the observation is
the history input such a policy reads (`sepsis_rl.data.views.history_states`): the k observations
before with the action given at each (its two normalised doses), then the latest, zeros before
admission. Everything else is the package's: actions 0..24 (5 * iv_bin + vaso_bin), transitions,
its reward (+1 on reaching survival, 0 otherwise: the return is survival) and episode cap; `info`
adds the true state (`mdp_state`).
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from sepsis_rl.cohort.icu_sepsis import FEATURES, import_icu_sepsis
from sepsis_rl.data.views import history_states
from sepsis_rl.errors import ParameterError

PACKAGE_ENV_ID = "Sepsis/ICU-Sepsis-v2"


class ObservedIcuSepsisEnv(gymnasium.Wrapper):
    """The package's environment with the observations of a policy trained on its logged stays."""

    def __init__(self, observation_noise: float = 0.0, history_steps: int = 0, **package_kwargs: Any) -> None:
        if not observation_noise >= 0:
            raise ParameterError("observation_noise", f"must be >= 0, got {observation_noise}")
        if history_steps < 0:
            raise ParameterError("history_steps", f"must be >= 0, got {history_steps}")
        import_icu_sepsis()
        # the checker runs on this wrapper, what a user meets (the package's own env hands out
        # shared info objects, which `_with_state` copies)
        super().__init__(gymnasium.make(PACKAGE_ENV_ID, disable_env_checker=True, **package_kwargs))
        self.observation_noise, self.history_steps = float(observation_noise), int(history_steps)
        self.centres = np.asarray(self.env.unwrapped.state_cluster_centers, dtype=np.float32)
        size = self.history_steps * (len(FEATURES) + 2) + len(FEATURES)
        self.observation_space = spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self._states: list[np.ndarray] = []  # the stay's observations so far
        self._actions: list[int] = []  # the action given after each

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        state, info = self.env.reset(seed=seed, options=options)
        self._states, self._actions = [], []
        return self._observe(state), _with_state(info, state)

    def step(self, action):
        self._actions.append(int(action))
        state, reward, terminated, truncated, info = self.env.step(action)
        return self._observe(state), reward, terminated, truncated, _with_state(info, state)

    def _observe(self, state: int) -> np.ndarray:
        observed = self.centres[state]
        if self.observation_noise > 0:
            noise = self.env.unwrapped.np_random.standard_normal(observed.shape)
            observed = (observed + self.observation_noise * noise).astype(np.float32)
        self._states.append(observed)
        if not self.history_steps:
            return observed
        states = np.stack(self._states[-(self.history_steps + 1) :])  # the rows the input reads
        given = self._actions[len(self._actions) - (len(states) - 1) :]  # at each but the latest
        actions = np.array([*given, 0], dtype=np.int64)  # the latest's action is not given yet (unread)
        return history_states(states, actions, np.zeros(len(states), np.int64), self.history_steps)[-1]


def _with_state(info: dict, state: int) -> dict:
    """The package's info (a copy: it hands out its own arrays and lists) and the true state."""
    return {**copy.deepcopy(info), "mdp_state": int(state)}
