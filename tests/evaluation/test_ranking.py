"""The ranking metrics on hand-computed cases."""

import numpy as np
import pytest

from sepsis_rl.evaluation.ranking import coverage, regret_points, spearman


def test_spearman_is_the_rank_correlation_and_ignores_missing_estimates():
    truths = np.array([1.0, 2.0, 3.0, 4.0])
    assert spearman(np.array([10.0, 20.0, 30.0, 40.0]) ** 3, truths) == pytest.approx(1.0)
    assert spearman(np.array([4.0, 3.0, 2.0, 1.0]), truths) == pytest.approx(-1.0)
    # one swap of four: 1 - 6 * 2 / (4 * 15)
    assert spearman(np.array([1.0, 3.0, 2.0, 4.0]), truths) == pytest.approx(0.8)
    # ties take their average rank: ranks (1.5, 1.5, 3, 4) against (1, 2, 3, 4)
    assert spearman(np.array([1.0, 1.0, 3.0, 4.0]), truths) == pytest.approx(
        np.corrcoef([1.5, 1.5, 3, 4], truths)[0, 1]
    )
    assert spearman(np.array([np.nan, 2.0, 3.0, 4.0]), truths) == pytest.approx(1.0)
    assert np.isnan(spearman(np.array([np.nan, np.nan, 3.0, 4.0]), truths))


def test_regret_is_the_picked_policys_mortality_above_the_best_in_points():
    mortality = np.array([0.15, 0.12, 0.20])
    assert regret_points(np.array([9.0, 10.0, 1.0]), mortality) == pytest.approx(0.0)
    assert regret_points(np.array([11.0, 10.0, 1.0]), mortality) == pytest.approx(3.0)
    # the best policy has no estimate: it cannot be picked, but it still sets the best mortality
    assert regret_points(np.array([1.0, np.nan, 2.0]), mortality) == pytest.approx(8.0)
    assert np.isnan(regret_points(np.full(3, np.nan), mortality))


def test_coverage_counts_intervals_that_hold_the_truth():
    truths = np.array([1.0, 2.0, 3.0, 4.0])
    low, high = np.array([0.0, 2.5, 2.0, np.nan]), np.array([2.0, 3.0, 3.0, np.nan])
    assert coverage(low, high, truths) == pytest.approx(2 / 3)  # the undefined interval is left out
    assert coverage(np.array([0.0, 3.0]), np.array([np.inf, np.inf]), truths[:2]) == pytest.approx(0.5)
    assert np.isnan(coverage(np.full(2, np.nan), np.full(2, np.nan), truths[:2]))


def test_spearman_interval_over_resampled_policies():
    from sepsis_rl.evaluation.ranking import spearman_interval

    truths = np.arange(30.0)
    # in order: every resample ranks perfectly, so the interval is the point
    assert spearman_interval(truths * 2, truths) == pytest.approx((1.0, 1.0))
    # noise about as large as the spread: an interval that holds the point and is wide
    noisy = truths + np.random.default_rng(1).normal(0, 10, 30)
    low, high = spearman_interval(noisy, truths)
    assert low < spearman(noisy, truths) < high and high - low > 0.2
    # few policies: wider than many of the same quality
    few_low, few_high = spearman_interval(noisy[:8], truths[:8])
    assert few_high - few_low > high - low
    assert np.isnan(spearman_interval(np.array([1.0, np.nan, 2.0]), np.arange(3.0))[0])  # < 3 finite
