"""One policy against the logged test split: pi_e, the Q-hat / V-hat model terms, and the WDR terms.

The evaluation policy pi_e is one form of the policy (`PolicyForm`: greedy, softmax(Q / T), or the
mixture with the physicians); without a form it is softmax(Q(s, .) / temperature), the paper's
choice (a policy without Q gives its own probabilities). Q-hat comes from fitted Q evaluation
of pi_e on the training split (`fqe`, default: a model of pi_e's value on the real outcome reward),
from the policy's own Q-function (`own`, the paper's reading, on whatever reward the policy was
trained with), or is left out (`none`: the WDR terms reduce to per-decision WIS).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np

from sepsis_rl.evaluation.estimators import OffPolicyTerms, StepLayout
from sepsis_rl.evaluation.forms import PolicyForm
from sepsis_rl.evaluation.fqe import FittedQEvaluation, FQEConfig
from sepsis_rl.policy.base import Policy

QModel = Literal["fqe", "own", "none"]


@dataclass(frozen=True)
class LoggedSteps:
    """The arrays of one split that evaluation reads; rows sorted by stay, then step."""

    states: np.ndarray  # [rows, D] float32, normalised
    actions: np.ndarray  # [rows] int64, the logged action 0..24
    rewards: np.ndarray  # [rows] float64, the real outcome reward
    done: np.ndarray  # [rows] bool, last step of the stay
    layout: StepLayout


@dataclass(frozen=True)
class PolicyEvaluation:
    """Per test row: pi_e of the logged action, Q-hat, V-hat, greedy action; and the padded terms."""

    pi_e: np.ndarray
    q_hat: np.ndarray
    v_hat: np.ndarray
    greedy_action: np.ndarray
    terms: OffPolicyTerms


def evaluate_policy(
    policy: Policy,
    train: LoggedSteps,
    test: LoggedSteps,
    pi_b: np.ndarray,
    temperature: float = 1.0,
    q_model: QModel = "fqe",
    fqe_config: FQEConfig | None = None,
    seed: int = 0,
    device: str = "cpu",
    progress: Callable[..., None] | None = None,
    form: PolicyForm | None = None,
    behaviour_train: np.ndarray | None = None,
    behaviour_test: np.ndarray | None = None,
) -> PolicyEvaluation:
    """`pi_b` [test rows] is the behaviour probability of each logged test action.

    `form` is the distribution evaluated (default: softmax at `temperature`); the mixture form
    reads pi_b(. | s) of every test row (`behaviour_test`, [rows, 25]) and, for FQE, of every
    training row (`behaviour_train`)."""
    form = form or PolicyForm("softmax", temperature=temperature)
    rows = np.arange(len(test.actions))
    pi_e_all = form.probabilities(policy, test.states, behaviour_test)
    if q_model == "none":
        q_all = np.zeros_like(pi_e_all)
    elif q_model == "own":
        q_all = policy.q_values(test.states)
        if q_all is None:
            raise ValueError("q_model 'own' needs a policy with a Q-function")
        q_all = np.asarray(q_all, dtype=np.float64)
    else:
        pi_e_train = form.probabilities(policy, train.states, behaviour_train)
        fqe = FittedQEvaluation(fqe_config, seed=seed, device=device)
        fqe.fit(train.states, train.actions, train.rewards, train.done, pi_e_train, progress)
        q_all = fqe.q_values(test.states)
    pi_e = pi_e_all[rows, test.actions]
    q_hat = q_all[rows, test.actions]
    v_hat = (pi_e_all * q_all).sum(axis=1)  # V(s) = sum_a pi_e(a|s) Q(s, a)
    terms = OffPolicyTerms.from_rows(test.layout, test.rewards, pi_e, pi_b, q_hat, v_hat)
    return PolicyEvaluation(pi_e, q_hat, v_hat, np.asarray(policy.greedy_action(test.states)), terms)
