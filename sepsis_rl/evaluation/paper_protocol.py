"""The paper's evaluation protocol (Sepsisrl/Ours.py, WDR_estimator and its training loop), kept
beside the estimators so that its number can be reproduced and compared with the other readings:

- pi_e is softmax(Q) of the policy's own Q-function, and the model term of WDR is that same Q;
- the reward is the one the policy was trained on (the relabelled, learned reward);
- pi_b is the raw share of the k = 300 nearest training states that took the logged action, a
  share of 0 read as 0.001 (the paper's code divides by it);
- each stay's estimate is clipped to [-15, 15].
"""

from __future__ import annotations

import numpy as np

from sepsis_rl.evaluation.config import PAPER_N_NEIGHBORS
from sepsis_rl.evaluation.estimators import REWARD_BOUND, wdr
from sepsis_rl.evaluation.forms import PolicyForm
from sepsis_rl.evaluation.off_policy import EvaluationInput, LoggedSteps, evaluate_policy
from sepsis_rl.policy.base import Policy

PAPER_FORM = PolicyForm("softmax", temperature=1.0)  # the paper's pi_e: softmax(Q)
PAPER_ZERO_PROBABILITY = 1e-3  # the paper's code divides by this where pi_b is 0


def paper_behaviour(logged_counts: np.ndarray) -> np.ndarray:
    """pi_b of each logged action, [rows]: `logged_counts` of the PAPER_N_NEIGHBORS nearest training
    states took it, a share of 0 read as PAPER_ZERO_PROBABILITY."""
    shares = np.asarray(logged_counts) / PAPER_N_NEIGHBORS
    return np.where(shares == 0, PAPER_ZERO_PROBABILITY, shares)


def paper_wdr(
    policy: Policy, train: LoggedSteps, test: LoggedSteps, pi_b: np.ndarray, device: str = "cpu"
) -> float:
    """The paper's number for a policy with a Q-function: WDR on `test` (whose rewards are those the
    policy was trained on) with its own Q and softmax(Q), against `pi_b` of `paper_behaviour`, each
    stay clipped to [-15, 15]."""
    evaluation = evaluate_policy(
        EvaluationInput(policy, train, test, pi_b, form=PAPER_FORM, q_model="own", device=device)
    )
    return float(wdr(evaluation.terms, clip=REWARD_BOUND)[0])
