"""`SepsisRL/ICU-Sepsis-v0`: the package's environment observed as preprocess writes its states
(the centre, plus noise), with the history input a policy of k steps reads, and its dynamics the
MDP's: a policy on observations survives in the loop as often as dynamic programming says. And
`sampled_outcome`, the truth of a policy with history: as dynamic programming where the history
is not read, as the environment's loop where it is."""

import gymnasium
import numpy as np
import pytest

import sepsis_rl.cohort  # noqa: F401  (registers the environments)
from sepsis_rl.data.views import history_states
from sepsis_rl.errors import ParameterError

pytest.importorskip("icu_sepsis")

from sepsis_rl.cohort.icu_sepsis import (  # noqa: E402
    FEATURES,
    N_LIVING,
    load_icu_sepsis,
    reference_policies,
    sampled_outcome,
    state_policy,
    true_outcome,
)

ENV_ID = "SepsisRL/ICU-Sepsis-v0"


@pytest.fixture(scope="module")
def mdp():
    return load_icu_sepsis()


def episode(env, actions, seed):
    """(observations, true states, actions given) of one episode of the fixed action cycle `actions`."""
    observation, info = env.reset(seed=seed)
    observations, states, given = [observation], [info["mdp_state"]], []
    while True:
        action = actions[len(given) % len(actions)]
        observation, _, terminated, truncated, info = env.step(action)
        given.append(action)
        if terminated or truncated:
            return np.array(observations), np.array(states), np.array(given)
        observations.append(observation)
        states.append(info["mdp_state"])


def test_each_observation_is_the_state_s_centre_and_the_history_input_of_the_stay(mdp):
    plain = gymnasium.make(ENV_ID)
    with_history = gymnasium.make(ENV_ID, history_steps=3)
    assert plain.observation_space.shape == (len(FEATURES),)
    assert with_history.observation_space.shape == (3 * (len(FEATURES) + 2) + len(FEATURES),)
    for seed in range(5):
        observations, states, given = episode(plain, [3, 17, 0, 24], seed)
        np.testing.assert_array_equal(observations, mdp.centres[states].astype(np.float32))
        inputs, states_again, _ = episode(with_history, [3, 17, 0, 24], seed)  # same seed: same stay
        np.testing.assert_array_equal(states_again, states)
        expected = history_states(observations, given[: len(observations)], np.zeros(len(states)), 3)
        np.testing.assert_array_equal(inputs, expected)
        assert with_history.observation_space.contains(inputs[-1])


def test_observation_noise_is_drawn_per_step_and_repeats_with_the_seed(mdp):
    env = gymnasium.make(ENV_ID, observation_noise=0.5)
    observations, _, _ = episode(env, [12], seed=1)
    again, _, _ = episode(env, [12], seed=1)
    np.testing.assert_array_equal(observations, again)
    stays = [episode(env, [12], seed) for seed in range(20)]
    errors = np.concatenate([observed - mdp.centres[states] for observed, states, _ in stays])
    assert abs(errors.std() - 0.5) < 0.03 and abs(errors.mean()) < 0.03


def test_a_policy_on_observations_survives_in_the_loop_as_dynamic_programming_says(mdp):
    """Acting on the sign of two features: the share of 3,000 episodes ending in survival (the
    package's return) against the exact survival of the same rule as a per-state policy."""

    env = gymnasium.make(ENV_ID)
    survival = true_outcome(mdp, state_policy(mdp, one_hot(rule), 0.0, 1, 0), REWARDS(mdp), 0.99).survival
    assert abs(survived_in_env(env, rule, 3000) - survival) <= 4 * np.sqrt(survival * (1 - survival) / 3000)


def rule(observations):
    """An action from the signs of GCS and SysBP."""
    return np.where(observations[:, 6] > 0, 3, 0) + np.where(observations[:, 8] < 0, 10, 0)


def one_hot(act):
    return lambda inputs: np.eye(25)[act(inputs)]


def REWARDS(mdp):  # noqa: N802
    return mdp.outcome_rewards(15.0)


def survived_in_env(env, act, episodes):
    """The share of `episodes` stays of `act` in the environment that end in survival (its return)."""
    total = 0.0
    for seed in range(episodes):
        observation, _ = env.reset(seed=seed)
        done = False
        while not done:
            observation, reward, terminated, truncated, _ = env.step(int(act(observation[None])[0]))
            total, done = total + reward, terminated or truncated
    return total / episodes


def test_the_sampled_outcome_is_the_exact_one_where_the_history_is_not_read(mdp):
    exact = true_outcome(mdp, state_policy(mdp, one_hot(rule), 0.0, 1, 0), REWARDS(mdp), 0.99)
    reads_now = one_hot(lambda inputs: rule(inputs[:, -len(FEATURES) :]))
    sampled = sampled_outcome(mdp, reads_now, 2, 20000, 0, 0.0, REWARDS(mdp), 0.99)
    assert sampled.mortality_ci[0] < exact.mortality < sampled.mortality_ci[1]
    assert abs(sampled.mean_return - exact.mean_return) < 0.3  # returns of +-15 over 20,000 stays
    again = sampled_outcome(mdp, reads_now, 2, 20000, 0, 0.0, REWARDS(mdp), 0.99)
    assert again == sampled  # same seed, same stays


def test_the_sampled_outcome_of_a_history_rule_is_the_environment_s(mdp):
    """A rule that reads the previous action (the optimal action, but none after any dose): sampled
    on the MDP's arrays and in the package's environment (whose history input is checked above),
    the two survivals agree within their noise; and differ from the optimal's."""
    optimal = reference_policies(mdp, REWARDS(mdp), 0.99)["optimal"].argmax(axis=1)

    state_of = {
        centre.tobytes(): state for state, centre in enumerate(mdp.centres[:N_LIVING].astype(np.float32))
    }

    def history_rule(inputs):
        state = np.array([state_of[row.tobytes()] for row in inputs[:, -len(FEATURES) :]])  # noise 0: exact
        return np.where(inputs[:, len(FEATURES) : len(FEATURES) + 2].sum(1) > 0, 0, optimal[state])

    sampled = sampled_outcome(mdp, one_hot(history_rule), 1, 10000, 0, 0.0, REWARDS(mdp), 0.99)
    in_env = survived_in_env(gymnasium.make(ENV_ID, history_steps=1), history_rule, 1500)
    p = sampled.survival
    assert abs(in_env - p) <= 4 * np.sqrt(p * (1 - p) * (1 / 1500 + 1 / 10000))
    best = true_outcome(mdp, np.eye(25)[optimal], REWARDS(mdp), 0.99)
    assert abs(best.survival - p) > 4 * np.sqrt(p * (1 - p) / 10000)


def test_bad_settings_name_their_parameter():
    with pytest.raises(ParameterError, match="observation_noise"):
        gymnasium.make(ENV_ID, observation_noise=-1.0)
    with pytest.raises(ParameterError, match="history_steps"):
        gymnasium.make(ENV_ID, history_steps=-1)
