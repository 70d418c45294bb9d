"""Off-policy estimators on a padded [N, T] layout: WIS, per-horizon WIS, per-decision WDR (eq. 14),
per-decision DR, and the direct method (DM).

Every estimator is a function of a few [N, T] arrays (`OffPolicyTerms`) and of optional patient
`counts` [B, N]: row b says how often each patient appears in bootstrap resample b. With counts of
ones the result is the point estimate, so the point estimate and its bootstrap share one code path,
and B resamples cost one matrix product instead of a Python loop.

Each estimator is the count-weighted mean over stays of one value per stay (for the weighted
estimators that value is the stay's term with its weight normalised to mean 1 within the
resample, as the paper's code computes it), so `clip` can bound each stay's value first: the
paper's per-trajectory clipping to [-15, 15] (`REWARD_BOUND`).

Steps past a trajectory's end are padding: reward, Q-hat and V-hat are 0 there and the
importance ratio is 1, so a finished trajectory keeps its last cumulative weight in the
normalisation of every later step (the weighted estimators' convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sepsis_rl.data.schema import TERMINAL_REWARD
from sepsis_rl.data.views import StepLayout, discounted_returns

GAMMA = 0.99  # the discount of every reported value (paper, appendix D.3)
REWARD_BOUND = TERMINAL_REWARD  # the paper clips each stay's estimate to [-15, 15]


@dataclass(frozen=True)
class OffPolicyTerms:
    """The [N, T] arrays that WIS and WDR are functions of (0 past the end; ratio 1 there)."""

    rewards: np.ndarray  # r_t, the real outcome reward of the logged step
    ratios: np.ndarray  # pi_e(a_t | s_t) / pi_b(a_t | s_t) for the logged action
    q_logged: np.ndarray  # Q-hat(s_t, a_t) of the evaluated policy (0 when no model)
    v: np.ndarray  # V-hat(s_t) = sum_a pi_e(a | s_t) Q-hat(s_t, a)
    lengths: np.ndarray  # [N]

    @classmethod
    def from_rows(
        cls,
        layout: StepLayout,
        rewards: np.ndarray,
        pi_e: np.ndarray,
        pi_b: np.ndarray,
        q_logged: np.ndarray | None = None,
        v: np.ndarray | None = None,
    ) -> OffPolicyTerms:
        """Flat per-row values (probabilities of the logged action) -> the padded terms."""
        zeros = np.zeros(len(rewards))
        return cls(
            rewards=layout.pad(rewards),
            ratios=layout.pad(np.asarray(pi_e, np.float64) / np.asarray(pi_b, np.float64), fill=1.0),
            q_logged=layout.pad(zeros if q_logged is None else q_logged),
            v=layout.pad(zeros if v is None else v),
            lengths=layout.lengths,
        )

    @property
    def n_patients(self) -> int:
        return len(self.lengths)


def _ones(terms: OffPolicyTerms) -> np.ndarray:
    return np.ones((1, terms.n_patients))


def _log_cumulative_weights(ratios: np.ndarray) -> np.ndarray:
    """log rho_t = sum_{k<=t} log ratio_k, -inf once a ratio is 0."""
    with np.errstate(divide="ignore"):
        return np.cumsum(np.log(ratios), axis=1)


def _scaled_cumulative_weights(ratios: np.ndarray) -> np.ndarray:
    """rho_t = prod_{k<=t} ratio_k, each step's column divided by its largest entry.

    Every weighted estimator below normalises the weights of one step across trajectories, which is
    invariant to that per-column scale; computing in logs keeps 18 products of large or tiny
    ratios from overflowing or underflowing.
    """
    log_rho = _log_cumulative_weights(ratios)
    column_max = log_rho.max(axis=0, keepdims=True)
    return np.exp(log_rho - np.where(np.isfinite(column_max), column_max, 0.0))


def _safe_ratio(numerator: np.ndarray, denominator: np.ndarray) -> np.ndarray:
    """numerator / denominator, 0 where the denominator is 0 (a term no resampled patient has)."""
    return np.divide(numerator, denominator, out=np.zeros_like(numerator), where=denominator > 0)


def _stay_mean(counts: np.ndarray, stay_values: np.ndarray, clip: float | None) -> np.ndarray:
    """[B] count-weighted mean over stays of per-stay values ([N] or [B, N]), each clipped to
    [-clip, clip] first when `clip` is given."""
    if clip is not None:
        stay_values = np.clip(stay_values, -clip, clip)
    # a stay drawn 0 times adds nothing, even where its value is undefined (NaN: a horizon with no
    # weight); a drawn stay with an undefined value makes the estimate undefined
    drawn = np.where(counts > 0, counts * np.broadcast_to(stay_values, counts.shape), 0.0)
    return drawn.sum(axis=1) / counts.sum(axis=1)


def _mean_weight(counts: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """Count-weighted mean of each column of rho ([N] or [N, T]) in each resample: [B] or [B, T]."""
    return (counts @ rho) / counts.sum(axis=1).reshape(-1, *([1] * (rho.ndim - 1)))


def observed_value(
    terms: OffPolicyTerms, counts: np.ndarray | None = None, gamma: float = GAMMA, clip: float | None = None
) -> np.ndarray:
    """The physician's (behaviour) value: the mean observed discounted return, [B]."""
    counts = _ones(terms) if counts is None else counts
    return _stay_mean(counts, discounted_returns(terms.rewards, gamma)[:, 0], clip)


def wis(
    terms: OffPolicyTerms, counts: np.ndarray | None = None, gamma: float = GAMMA, clip: float | None = None
) -> np.ndarray:
    """Trajectory-wise weighted importance sampling, [B]:
    sum_i rho^i G^i / sum_i rho^i with rho^i the product of the ratios over the whole stay
    (NaN when no stay has weight, e.g. a greedy policy no logged stay follows throughout)."""
    counts = _ones(terms) if counts is None else counts
    rho = _scaled_cumulative_weights(terms.ratios)[:, -1]  # the last column: whole-stay weights
    with np.errstate(divide="ignore", invalid="ignore"):
        stay_values = (rho * discounted_returns(terms.rewards, gamma)[:, 0])[None, :] / _mean_weight(
            counts, rho
        )[:, None]
    return _stay_mean(counts, stay_values, clip)


def _horizon_groups(terms: OffPolicyTerms) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(each stay's length group [N], membership [N, L] one-hot of it, whole-stay rho scaled within
    each group [N])."""
    horizons, group = np.unique(terms.lengths, return_inverse=True)
    membership = np.zeros((terms.n_patients, len(horizons)))
    membership[np.arange(terms.n_patients), group] = 1.0
    with np.errstate(divide="ignore"):
        log_rho = np.log(terms.ratios).sum(axis=1)
    # scale within each horizon group (the normalisation is per group)
    group_max = np.full(len(horizons), -np.inf)
    np.maximum.at(group_max, group, log_rho)
    shift = np.where(np.isfinite(group_max), group_max, 0.0)[group]
    return group, membership, np.exp(log_rho - shift)


def per_horizon_wis(
    terms: OffPolicyTerms, counts: np.ndarray | None = None, gamma: float = GAMMA, clip: float | None = None
) -> np.ndarray:
    """Per-horizon WIS (Doroudi et al., 2017), [B]: WIS within each group of stays of equal length,
    averaged with the groups' shares of patients, so long and short stays are not weighed
    against each other by their very different ratio products. NaN when a horizon's stays all
    have weight 0 (its WIS is undefined, as for a greedy policy no stay of that length follows)."""
    counts = _ones(terms) if counts is None else counts
    group, membership, rho = _horizon_groups(terms)
    # the mean weight of each group in each resample, [B, L]; groups no resampled stay is in do not matter
    group_mean = _safe_ratio(counts @ (membership * rho[:, None]), counts @ membership)
    with np.errstate(divide="ignore"):
        inverse = np.where(group_mean > 0, 1.0 / group_mean, np.nan)[:, group]  # [B, N]
    return _stay_mean(counts, (rho * discounted_returns(terms.rewards, gamma)[:, 0])[None, :] * inverse, clip)


def wdr(
    terms: OffPolicyTerms, counts: np.ndarray | None = None, gamma: float = GAMMA, clip: float | None = None
) -> np.ndarray:
    """Per-decision weighted doubly robust estimate, [B].

    eq. 14: WDR = sum_i sum_t gamma^t w_t^i r_t - sum_i sum_t gamma^t (w_t^i Q(s_t, a_t) - w_{t-1}^i V(s_t)),
    with w_t^i = rho_t^i / sum_j rho_t^j (normalised across trajectories at each step) and
    w_{-1}^i = 1 / N. Under a bootstrap resample patient i enters every sum `counts[b, i]` times.
    Stay i's value is its inner sum with N w_t^i in place of w_t^i.
    """
    counts = _ones(terms) if counts is None else counts
    rho = _scaled_cumulative_weights(terms.ratios)
    rho_previous = np.concatenate([np.ones((terms.n_patients, 1)), rho[:, :-1]], axis=1)
    discount = gamma ** np.arange(rho.shape[1])
    # discount / mean weight of each step in each resample, [B, T]; 0 where no resampled stay has weight
    scale = _safe_ratio(
        np.broadcast_to(discount, (len(counts), len(discount))).copy(), _mean_weight(counts, rho)
    )
    scale_previous = _safe_ratio(
        np.broadcast_to(discount, scale.shape).copy(), _mean_weight(counts, rho_previous)
    )
    stay_values = (
        scale @ (rho * (terms.rewards - terms.q_logged)).T + scale_previous @ (rho_previous * terms.v).T
    )
    return _stay_mean(counts, stay_values, clip)


def dr(
    terms: OffPolicyTerms, counts: np.ndarray | None = None, gamma: float = GAMMA, clip: float | None = None
) -> np.ndarray:
    """Per-decision doubly robust estimate (Jiang and Li, 2016), [B]: the mean over stays of
    sum_t gamma^t (rho_t r_t - (rho_t Q(s_t, a_t) - rho_{t-1} V(s_t))), rho_t the unnormalised product
    of the ratios up to t (rho_{-1} = 1). Unbiased where WDR is consistent, with larger variance."""
    counts = _ones(terms) if counts is None else counts
    rho = np.exp(_log_cumulative_weights(terms.ratios))
    rho_previous = np.concatenate([np.ones((terms.n_patients, 1)), rho[:, :-1]], axis=1)
    discount = gamma ** np.arange(rho.shape[1])
    stay_values = (rho * (terms.rewards - terms.q_logged) + rho_previous * terms.v) @ discount
    return _stay_mean(counts, stay_values, clip)


def direct_method(
    terms: OffPolicyTerms, counts: np.ndarray | None = None, gamma: float = GAMMA, clip: float | None = None
) -> np.ndarray:
    """The direct method, [B]: the mean over stays of the model's V-hat(s_0) (no importance weights;
    as good as the Q-model). `gamma` is accepted for a common signature (V-hat already discounts)."""
    counts = _ones(terms) if counts is None else counts
    return _stay_mean(counts, terms.v[:, 0], clip)


ESTIMATORS = {"wis": wis, "per_horizon_wis": per_horizon_wis, "wdr": wdr, "dr": dr, "dm": direct_method}


def trajectory_weights(terms: OffPolicyTerms) -> np.ndarray:
    """[N] normalised whole-stay importance weights w^i = rho^i / sum_j rho^j (sum to 1; NaN when
    every stay has weight 0)."""
    rho = _scaled_cumulative_weights(terms.ratios)[:, -1]
    with np.errstate(invalid="ignore"):
        return rho / rho.sum()


def estimator_weights(estimator: str, terms: OffPolicyTerms) -> np.ndarray:
    """[N] the normalised weight (sum 1) each stay carries in `estimator`'s value: the whole-stay
    weights for WIS, WDR and DR (a finished stay keeps its last weight), the within-horizon weights
    times the horizon's share for per-horizon WIS, 1 / N for DM."""
    if estimator == "dm":
        return np.full(terms.n_patients, 1.0 / terms.n_patients)
    if estimator == "per_horizon_wis":
        _, membership, rho = _horizon_groups(terms)
        share = membership.sum(axis=0) / terms.n_patients
        weights = membership @ _safe_ratio(share, membership.T @ rho) * rho
        with np.errstate(invalid="ignore"):
            return weights / weights.sum()
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator: unknown {estimator!r} (use {', '.join(ESTIMATORS)})")
    return trajectory_weights(terms)


def effective_sample_size(weights: np.ndarray) -> float:
    """Kish's effective sample size (sum w)^2 / sum w^2: N for equal weights, 1 when one stay dominates."""
    weights = np.asarray(weights, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return float(weights.sum() ** 2 / np.square(weights).sum())
