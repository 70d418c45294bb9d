"""Whole off-policy evaluations on small logged cohorts: the physician's own policy and a copying policy."""

import numpy as np
import pytest

from sepsis_rl.data.views import LoggedSteps, StepLayout
from sepsis_rl.evaluation.behaviour import KNNBehaviourPolicy
from sepsis_rl.evaluation.bootstrap import bootstrap
from sepsis_rl.evaluation.config import FQEConfig, KNNBehaviourConfig
from sepsis_rl.evaluation.estimators import (
    direct_method,
    effective_sample_size,
    observed_value,
    trajectory_weights,
    wdr,
    wis,
)
from sepsis_rl.evaluation.forms import PolicyForm
from sepsis_rl.evaluation.fqe import FittedQEvaluation
from sepsis_rl.evaluation.off_policy import EvaluationInput, FQEFit, evaluate_policy, fqe_model_terms

CLUSTER_ACTIONS = np.array([0, 6, 12, 24])  # the physician's action in each cluster


def cluster_of(states):
    """The cluster a state was drawn around (centres 10 apart, noise sd 1)."""
    return np.where(states.max(axis=1) < 5, 0, states.argmax(axis=1) + 1)


def logged_stays(n_stays, seed, deterministic_physician=False, fixed_length=None):
    """A small logged cohort: 3-d states around 4 cluster centres (one per stay), the physician's
    action a function of the cluster (or that with 20% random actions), terminal reward +-15 with
    death more likely in clusters 2 and 3."""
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
    return LoggedSteps(states, actions.astype(np.int64), rewards, done, layout)


SMALL_FQE = FQEConfig(n_iterations=10, steps_per_iteration=100, hidden=32, batch_size=256)


def behaviour_probabilities(physician, steps):
    return physician.action_probabilities(steps.states)[np.arange(len(steps.actions)), steps.actions]


def test_physician_policy_recovers_the_observed_return():
    train = logged_stays(500, seed=0)
    test = logged_stays(300, seed=1)
    physician = KNNBehaviourPolicy(KNNBehaviourConfig(n_neighbors=100)).fit(train.states, train.actions)
    pi_b = behaviour_probabilities(physician, test)
    result = evaluate_policy(EvaluationInput(physician, train, test, pi_b, fqe_config=SMALL_FQE))
    terms = result.terms
    observed = observed_value(terms)[0]
    assert np.allclose(terms.ratios, 1.0)  # pi_e is pi_b: every importance ratio is 1
    assert wis(terms)[0] == pytest.approx(observed)
    interval = bootstrap(lambda counts: wdr(terms, counts), terms.n_patients, n_resamples=1000, seed=0)
    assert interval.low < observed < interval.high
    # FQE learned the value: at the first step, V ~ 0.99^(T-1) * 15 * (1 - 2 p_died), about
    # 11 in cluster 0 (p = 0.1) and -3 in cluster 3 (p = 0.6)
    first = test.layout.row_step == 0
    cluster = cluster_of(test.states[first])
    v_first = result.v_hat[first]
    assert v_first[cluster == 0].mean() - v_first[cluster == 3].mean() > 8


def test_policy_copying_the_physician_has_weights_near_one():
    train = logged_stays(400, seed=2, deterministic_physician=True)
    test = logged_stays(200, seed=3, deterministic_physician=True, fixed_length=6)

    class CopyPhysician:
        """Puts all probability on the cluster's action, as the physician always does here."""

        n_actions = 25

        def action_probabilities(self, states, temperature=1.0):
            return np.eye(25)[self.greedy_action(states)]

        def q_values(self, states):
            return None

        def greedy_action(self, states):
            return CLUSTER_ACTIONS[cluster_of(states)]

    physician = KNNBehaviourPolicy(KNNBehaviourConfig(n_neighbors=50)).fit(train.states, train.actions)
    pi_b = behaviour_probabilities(physician, test)
    result = evaluate_policy(EvaluationInput(CopyPhysician(), train, test, pi_b, q_model="none"))
    assert np.array_equal(result.greedy_action, test.actions)
    real = result.terms.ratios[result.terms.ratios != 1.0]
    assert real == pytest.approx(1.0, abs=0.03)  # pi_b = 1 / (1 + 24 * floor) on the logged action
    weights = trajectory_weights(result.terms) * result.terms.n_patients
    assert weights == pytest.approx(1.0, abs=0.01)
    assert effective_sample_size(weights) == pytest.approx(200, rel=0.01)
    assert wdr(result.terms)[0] == pytest.approx(observed_value(result.terms)[0], abs=1e-6)


def test_own_q_model_needs_a_q_function():
    train = logged_stays(50, seed=4)
    physician = KNNBehaviourPolicy(KNNBehaviourConfig(n_neighbors=10)).fit(train.states, train.actions)
    with pytest.raises(ValueError, match="Q-function"):
        evaluate_policy(EvaluationInput(physician, train, train, np.ones(len(train.actions)), q_model="own"))


def test_fqe_refits_vary_the_model_and_given_terms_are_not_refitted(monkeypatch):
    train, test = logged_stays(150, seed=5), logged_stays(60, seed=6)
    physician = KNNBehaviourPolicy(KNNBehaviourConfig(n_neighbors=30)).fit(train.states, train.actions)
    pi_b = behaviour_probabilities(physician, test)
    form = PolicyForm("softmax")
    pi_e_train, pi_e_test = (form.probabilities(physician, steps.states) for steps in (train, test))
    config = FQEConfig(n_iterations=9, steps_per_iteration=30, hidden=16, batch_size=128)
    fits = fqe_model_terms(
        train, test, [pi_e_train], [pi_e_test], [FQEFit(0, refit) for refit in range(3)], config
    )
    fitted_here = evaluate_policy(EvaluationInput(physician, train, test, pi_b, form=form, fqe_config=config))
    assert np.array_equal(
        fitted_here.v_hat, fits[0].v_hat
    )  # fit 0 (stacked) is the FQE evaluate_policy fits alone
    assert not np.allclose(fits[1].v_hat, fits[2].v_hat)  # other stays and seeds: another model

    def no_fit(*args, **kwargs):
        raise AssertionError("FQE was fitted although its terms were given")

    monkeypatch.setattr(FittedQEvaluation, "fit", no_fit)
    given = evaluate_policy(
        EvaluationInput(physician, train, test, pi_b, form=form, model=fits[0], refits=fits[1:])
    )
    assert direct_method(given.terms)[0] == direct_method(fitted_here.terms)[0]
    assert len(given.refit_terms) == 2
    assert np.array_equal(given.refit_terms[1].v, test.layout.pad(fits[2].v_hat))
    assert np.array_equal(given.refit_terms[1].ratios, given.terms.ratios)  # only the model differs
