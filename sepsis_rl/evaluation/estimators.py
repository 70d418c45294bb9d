"""Off-policy estimators on a padded [N, T] layout: WIS, per-horizon WIS and per-decision WDR (eq. 14).

Every estimator is a function of a few [N, T] arrays (`OffPolicyTerms`) and of optional patient
`counts` [B, N]: row b says how often each patient appears in bootstrap resample b. With counts of
ones the result is the point estimate, so the point estimate and its bootstrap share one code path,
and B resamples cost one matrix product instead of a Python loop.

Steps past a trajectory's end are padding: reward, Q-hat and V-hat are 0 there and the
importance ratio is 1, so a finished trajectory keeps its last cumulative weight in the
normalisation of every later step (the weighted estimators' convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GAMMA = 0.99  # the discount of every reported value (paper, appendix D.3)


@dataclass(frozen=True)
class StepLayout:
    """Where each flat row (sorted by episode, then step) sits in the padded [N, T] layout."""

    episode_ids: np.ndarray  # [N] the distinct episodes in row order
    lengths: np.ndarray  # [N] steps per episode
    row_episode: np.ndarray  # [rows] padded row index of each flat row
    row_step: np.ndarray  # [rows] step position of each flat row

    @classmethod
    def from_episode_ids(cls, row_episode_ids: np.ndarray) -> StepLayout:
        """Rows must be grouped by episode (contiguous) and in step order within an episode."""
        row_episode_ids = np.asarray(row_episode_ids)
        starts = np.flatnonzero(np.r_[True, row_episode_ids[1:] != row_episode_ids[:-1]])
        episode_ids = row_episode_ids[starts]
        if len(np.unique(episode_ids)) != len(episode_ids):
            raise ValueError("rows of one episode are not contiguous; sort by episode, then step")
        lengths = np.diff(np.r_[starts, len(row_episode_ids)])
        row_episode = np.repeat(np.arange(len(starts)), lengths)
        row_step = np.arange(len(row_episode_ids)) - np.repeat(starts, lengths)
        return cls(episode_ids, lengths, row_episode, row_step)

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.lengths), int(self.lengths.max(initial=0))

    @property
    def mask(self) -> np.ndarray:
        """[N, T] true on real steps."""
        return np.arange(self.shape[1])[None, :] < self.lengths[:, None]

    def pad(self, values: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """Flat per-row values [rows] -> [N, T] float64, `fill` past each episode's end."""
        padded = np.full(self.shape, fill, dtype=np.float64)
        padded[self.row_episode, self.row_step] = values
        return padded

    def flatten(self, padded: np.ndarray) -> np.ndarray:
        """[N, T] -> flat per-row values [rows], the inverse of `pad`."""
        return padded[self.row_episode, self.row_step]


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


def discounted_returns(rewards: np.ndarray, gamma: float = GAMMA) -> np.ndarray:
    """[N, T] rewards (0-padded) -> [N] sum_t gamma^t r_t."""
    return rewards @ gamma ** np.arange(rewards.shape[1])


def _ones(terms: OffPolicyTerms) -> np.ndarray:
    return np.ones((1, terms.n_patients))


def _scaled_cumulative_weights(ratios: np.ndarray) -> np.ndarray:
    """rho_t = prod_{k<=t} ratio_k, each step's column divided by its largest entry.

    Every estimator below normalises the weights of one step across trajectories, which is
    invariant to that per-column scale; computing in logs keeps 18 products of large or tiny
    ratios from overflowing or underflowing.
    """
    with np.errstate(divide="ignore"):
        log_rho = np.cumsum(np.log(ratios), axis=1)
    column_max = log_rho.max(axis=0, keepdims=True)
    return np.exp(log_rho - np.where(np.isfinite(column_max), column_max, 0.0))


def _safe_ratio(numerator: np.ndarray, denominator: np.ndarray) -> np.ndarray:
    """numerator / denominator, 0 where the denominator is 0 (a term no resampled patient has)."""
    return np.divide(numerator, denominator, out=np.zeros_like(numerator), where=denominator > 0)


def observed_value(terms: OffPolicyTerms, counts: np.ndarray | None = None, gamma: float = GAMMA) -> np.ndarray:
    """The physician's (behaviour) value: the mean observed discounted return, [B]."""
    counts = _ones(terms) if counts is None else counts
    return counts @ discounted_returns(terms.rewards, gamma) / counts.sum(axis=1)


def wis(terms: OffPolicyTerms, counts: np.ndarray | None = None, gamma: float = GAMMA) -> np.ndarray:
    """Trajectory-wise weighted importance sampling, [B]:
    sum_i rho^i G^i / sum_i rho^i with rho^i the product of the ratios over the whole stay."""
    counts = _ones(terms) if counts is None else counts
    rho = _scaled_cumulative_weights(terms.ratios)[:, -1]  # the last column: whole-stay weights
    return (counts @ (rho * discounted_returns(terms.rewards, gamma))) / (counts @ rho)


def per_horizon_wis(terms: OffPolicyTerms, counts: np.ndarray | None = None, gamma: float = GAMMA) -> np.ndarray:
    """Per-horizon WIS (Doroudi et al., 2017), [B]: WIS within each group of stays of equal length,
    averaged with the groups' shares of patients, so long and short stays are not weighed
    against each other by their very different ratio products."""
    counts = _ones(terms) if counts is None else counts
    returns = discounted_returns(terms.rewards, gamma)
    horizons, group = np.unique(terms.lengths, return_inverse=True)
    membership = np.zeros((terms.n_patients, len(horizons)))
    membership[np.arange(terms.n_patients), group] = 1.0
    with np.errstate(divide="ignore"):
        log_rho = np.log(terms.ratios).sum(axis=1)
    # scale within each horizon group (the normalisation is per group)
    group_max = np.full(len(horizons), -np.inf)
    np.maximum.at(group_max, group, log_rho)
    shift = np.where(np.isfinite(group_max), group_max, 0.0)[group]
    rho = np.exp(log_rho - shift)
    share = (counts @ membership) / counts.sum(axis=1, keepdims=True)  # [B, L]
    group_wis = _safe_ratio(counts @ (membership * (rho * returns)[:, None]), counts @ (membership * rho[:, None]))
    return (share * group_wis).sum(axis=1)


def wdr(terms: OffPolicyTerms, counts: np.ndarray | None = None, gamma: float = GAMMA) -> np.ndarray:
    """Per-decision weighted doubly robust estimate, [B].

    eq. 14: WDR = sum_i sum_t gamma^t w_t^i r_t - sum_i sum_t gamma^t (w_t^i Q(s_t, a_t) - w_{t-1}^i V(s_t)),
    with w_t^i = rho_t^i / sum_j rho_t^j (normalised across trajectories at each step) and
    w_{-1}^i = 1 / N. Under a bootstrap resample patient i enters every sum `counts[b, i]` times.
    """
    counts = _ones(terms) if counts is None else counts
    rho = _scaled_cumulative_weights(terms.ratios)
    rho_previous = np.concatenate([np.ones((terms.n_patients, 1)), rho[:, :-1]], axis=1)
    discount = gamma ** np.arange(rho.shape[1])
    weighted_model_error = _safe_ratio(counts @ (rho * (terms.rewards - terms.q_logged)), counts @ rho)
    weighted_baseline = _safe_ratio(counts @ (rho_previous * terms.v), counts @ rho_previous)
    return (weighted_model_error + weighted_baseline) @ discount


def trajectory_weights(terms: OffPolicyTerms) -> np.ndarray:
    """[N] normalised whole-stay importance weights w^i = rho^i / sum_j rho^j (sum to 1)."""
    rho = _scaled_cumulative_weights(terms.ratios)[:, -1]
    return rho / rho.sum()


def effective_sample_size(weights: np.ndarray) -> float:
    """Kish's effective sample size (sum w)^2 / sum w^2: N for equal weights, 1 when one stay dominates."""
    weights = np.asarray(weights, dtype=np.float64)
    return float(weights.sum() ** 2 / np.square(weights).sum())
