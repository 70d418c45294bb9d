"""Policy forms: greedy, softmax and the mixture with the physicians, and their use as pi_e."""

import numpy as np
import pytest

from sepsis_rl.data.views import LoggedSteps, StepLayout
from sepsis_rl.evaluation.forms import PolicyForm
from sepsis_rl.evaluation.off_policy import EvaluationInput, evaluate_policy


class TwoStatePolicy:
    """Q(s, a) = s[0] * (a == 3) + (a == 7): greedy 3 where s[0] > 1, else 7."""

    n_actions = 25

    def q_values(self, states):
        q = np.zeros((len(states), 25))
        q[:, 3] = states[:, 0]
        q[:, 7] = 1.0
        return q

    def action_probabilities(self, states, temperature=1.0):
        q = self.q_values(states) / temperature
        q = np.exp(q - q.max(axis=1, keepdims=True))
        return q / q.sum(axis=1, keepdims=True)

    def greedy_action(self, states):
        return self.q_values(states).argmax(axis=1)


STATES = np.array([[2.0], [0.0]])
BEHAVIOUR = np.full((2, 25), 1 / 25)


def test_greedy_softmax_and_mixture_by_hand():
    policy = TwoStatePolicy()
    greedy = PolicyForm("greedy").probabilities(policy, STATES)
    assert greedy.argmax(axis=1).tolist() == [3, 7] and greedy.sum(axis=1).tolist() == [1, 1]
    softmax = PolicyForm("softmax", temperature=2.0).probabilities(policy, STATES)
    assert np.allclose(softmax, policy.action_probabilities(STATES, 2.0))
    mixture = PolicyForm("mixture", mixture_eps=0.2).probabilities(policy, STATES, BEHAVIOUR)
    assert mixture[0, 3] == pytest.approx(0.8 + 0.2 / 25) and mixture[0, 0] == pytest.approx(0.2 / 25)
    assert np.allclose(mixture.sum(axis=1), 1.0)
    assert PolicyForm("mixture", mixture_eps=0.2).describe() == "mixture (eps = 0.2)"


def test_form_errors_name_the_parameter():
    with pytest.raises(ValueError, match="behaviour"):
        PolicyForm("mixture").probabilities(TwoStatePolicy(), STATES)
    with pytest.raises(ValueError, match="mixture_eps"):
        PolicyForm("mixture", mixture_eps=1.5)
    with pytest.raises(ValueError, match="temperature"):
        PolicyForm("softmax", temperature=0)
    with pytest.raises(ValueError, match="form"):
        PolicyForm("boltzmann")


def test_action_distribution_for_the_simulator():
    policy = TwoStatePolicy()
    assert PolicyForm("greedy").action_distribution(policy) is None
    distribution = PolicyForm("mixture", mixture_eps=0.5).action_distribution(
        policy, lambda states: BEHAVIOUR
    )
    assert np.allclose(
        distribution(STATES), PolicyForm("mixture", mixture_eps=0.5).probabilities(policy, STATES, BEHAVIOUR)
    )
    with pytest.raises(ValueError, match="behaviour"):
        PolicyForm("mixture").action_distribution(policy)


class CountingBehaviour:
    """pi_b: half on action 0, a quarter on 3 and on 24; keeps the states it was asked about."""

    def __init__(self):
        self.asked = []

    def __call__(self, states):
        self.asked.append(len(states))
        probabilities = np.zeros((len(states), 25))
        probabilities[:, [0, 3, 24]] = [0.5, 0.25, 0.25]
        return probabilities


def test_the_mixture_samples_by_composition_and_reads_pi_b_only_where_the_physicians_act():
    policy, behaviour = TwoStatePolicy(), CountingBehaviour()
    distribution = PolicyForm("mixture", mixture_eps=0.1).action_distribution(policy, behaviour)
    # by hand: 0.05 < eps takes pi_b at 0.05 / 0.1 = 0.5, the first action reaching it (0); 0.5 the greedy 7
    assert distribution.sample(STATES, np.array([0.05, 0.5])).tolist() == [0, 7]
    assert behaviour.asked == [1]  # one state, the one whose draw took the physicians' component
    # in law: the draws' frequencies are the mixture's probabilities (eps 0.2 at the state whose greedy is 3)
    mixture = PolicyForm("mixture", mixture_eps=0.2)
    states = np.repeat(STATES[:1], 40_000, axis=0)
    uniforms = np.random.default_rng(0).random(len(states))
    drawn = mixture.action_distribution(policy, behaviour).sample(states, uniforms)
    expected = mixture.probabilities(policy, states[:1], behaviour(states[:1]))[0]
    assert expected[[0, 3, 24]] == pytest.approx([0.1, 0.85, 0.05])
    frequencies = np.bincount(drawn, minlength=25) / len(drawn)
    assert np.abs(frequencies - expected).max() < 4 * np.sqrt(0.25 / len(drawn))
    assert behaviour.asked[1] == int((uniforms < 0.2).sum())  # pi_b of the eps share only
    # eps 0: the greedy policy, pi_b never read
    never = CountingBehaviour()
    greedy = (
        PolicyForm("mixture", mixture_eps=0.0).action_distribution(policy, never).sample(STATES, uniforms[:2])
    )
    assert greedy.tolist() == [3, 7] and never.asked == []


def test_the_softmax_samples_its_probabilities_by_inverse_cdf():
    policy, uniforms = TwoStatePolicy(), np.array([0.3, 0.99])
    distribution = PolicyForm("softmax", temperature=2.0).action_distribution(policy)
    cumulative = np.cumsum(policy.action_probabilities(STATES, 2.0), axis=1)
    assert distribution.sample(STATES, uniforms).tolist() == [
        int((cumulative[row] < uniforms[row]).sum()) for row in range(2)
    ]


def test_mixture_keeps_every_logged_ratio_at_least_eps():
    # 4 stays of 2 steps; the logged actions disagree with the greedy one half the time
    layout = StepLayout.from_episode_ids(np.repeat(np.arange(4), 2))
    states = np.array([[2.0], [0.0]] * 4)
    actions = np.array([3, 7, 3, 0, 5, 7, 5, 0])
    rewards = np.tile([0.0, 15.0], 4)
    done = np.tile([False, True], 4)
    steps = LoggedSteps(states, actions, rewards, done, layout)
    behaviour = np.full((8, 25), 1 / 25)
    pi_b = behaviour[np.arange(8), actions]
    mixture = evaluate_policy(
        EvaluationInput(
            TwoStatePolicy(),
            steps,
            steps,
            pi_b,
            form=PolicyForm("mixture", mixture_eps=0.1),
            q_model="none",
            behaviour_test=behaviour,
        )
    )
    greedy = evaluate_policy(
        EvaluationInput(TwoStatePolicy(), steps, steps, pi_b, form=PolicyForm("greedy"), q_model="none")
    )
    ratios = mixture.terms.ratios[layout.mask]
    assert ratios.min() == pytest.approx(0.1) and ratios.max() == pytest.approx(25 * 0.9 + 0.1)
    assert np.count_nonzero(greedy.terms.ratios[layout.mask] == 0) == 4  # greedy: 0 for every disagreement
