"""Why a learned policy ranks where it does: support, over-estimation and distance to the physicians.

On logged states s_i (a split's rows) with the physicians' action a_i, the policy's greedy action
g_i, the KNN physician policy pi_b(. | s_i) and the realised discounted return-to-go G_i of the
logged stay (on the reward the policy was trained with):

    unsupported_share = mean_i 1[pi_b(g_i | s_i) < 0.01]        actions the physicians almost never take there
    physician_probability = mean_i pi_b(g_i | s_i)               how usual the policy's choice is
    mean_greedy_q   = mean_i Q(s_i, g_i)                         what the policy believes it will get
    mean_logged_q   = mean_i Q(s_i, a_i)                         ... for what the physicians did
    mean_return     = mean_i G_i                                 what the physicians' actions got
    overestimation  = mean_greedy_q - mean_return                optimism of the greedy choice
    action_tv       = 1/2 sum_a |f_policy(a) - f_logged(a)|      total variation of the action histograms
    agreement       = mean_i 1[g_i = a_i]

Q of a greedy action is compared with the physicians' realised return because that is the only
return the data holds: a policy much better than the physicians may exceed it honestly, but a
gap far above the logged Q (mean_greedy_q >> mean_logged_q) in states where the greedy action is
unsupported is the signature of extrapolation.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from sepsis_rl.policy.base import Policy

UNSUPPORTED_PROBABILITY = 0.01


@dataclass(frozen=True)
class PolicyDiagnostics:
    unsupported_share: float
    physician_probability: float
    mean_greedy_q: float | None  # None for a policy without a Q-function (bc)
    mean_logged_q: float | None
    mean_return: float
    overestimation: float | None
    action_tv: float
    agreement: float

    def to_dict(self) -> dict[str, float | None]:
        return asdict(self)


def action_histogram(actions: np.ndarray, n_actions: int) -> np.ndarray:
    """The share of each action, [n_actions]."""
    counts = np.bincount(np.asarray(actions, dtype=np.int64), minlength=n_actions).astype(np.float64)
    return counts / max(counts.sum(), 1.0)


def diagnose(
    policy: Policy,
    states: np.ndarray,
    logged_actions: np.ndarray,
    returns_to_go: np.ndarray,
    behaviour_probabilities: np.ndarray,
    unsupported_below: float = UNSUPPORTED_PROBABILITY,
) -> PolicyDiagnostics:
    """The diagnostics above; `behaviour_probabilities` is pi_b(. | s_i) as [N, n_actions]."""
    behaviour_probabilities = np.asarray(behaviour_probabilities, dtype=np.float64)
    n_rows, n_actions = behaviour_probabilities.shape
    logged_actions = np.asarray(logged_actions, dtype=np.int64)
    if len(states) != n_rows or len(logged_actions) != n_rows or len(returns_to_go) != n_rows:
        raise ValueError(
            f"states, logged_actions, returns_to_go and behaviour_probabilities must have the same rows, "
            f"got {len(states)}, {len(logged_actions)}, {len(returns_to_go)}, {n_rows}"
        )
    rows = np.arange(n_rows)
    greedy = np.asarray(policy.greedy_action(states), dtype=np.int64)
    physician_probability = behaviour_probabilities[rows, greedy]
    q = policy.q_values(states)
    mean_return = float(np.mean(returns_to_go))
    greedy_q = logged_q = overestimation = None
    if q is not None:
        q = np.asarray(q, dtype=np.float64)
        greedy_q, logged_q = float(q[rows, greedy].mean()), float(q[rows, logged_actions].mean())
        overestimation = greedy_q - mean_return
    tv = 0.5 * float(
        np.abs(action_histogram(greedy, n_actions) - action_histogram(logged_actions, n_actions)).sum()
    )
    return PolicyDiagnostics(
        unsupported_share=float((physician_probability < unsupported_below).mean()),
        physician_probability=float(physician_probability.mean()),
        mean_greedy_q=greedy_q,
        mean_logged_q=logged_q,
        mean_return=mean_return,
        overestimation=overestimation,
        action_tv=tv,
        agreement=float((greedy == logged_actions).mean()),
    )
