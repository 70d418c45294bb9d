"""The patient-level bootstrap on the hand-computed two-trajectory case, its count matrices, and
the model-error widening of an interval."""

import numpy as np
import pytest

from sepsis_rl.evaluation.bootstrap import BootstrapResult, bootstrap, resample_counts, with_model_error
from sepsis_rl.evaluation.estimators import wdr

GAMMA = 0.5  # as in the hand computation of test_estimators


def test_resample_counts_draw_n_patients_uniformly():
    counts = resample_counts(5, 4000, np.random.default_rng(0))
    assert counts.shape == (4000, 5)
    assert np.all(counts.sum(axis=1) == 5)
    assert counts.mean(axis=0) == pytest.approx(np.ones(5), abs=0.05)


def test_bootstrap_of_two_patients_by_hand(two_trajectories):
    # resamples of {A, B}: AA (1/4) -> 10.5, BB (1/4) -> -14, AB or BA (1/2) -> 6.5 (see test_estimators)
    terms = two_trajectories
    values_seen = []

    def statistic(counts):
        values = wdr(terms, counts, gamma=GAMMA)
        values_seen.append(values)
        return values

    result = bootstrap(statistic, n_patients=2, n_resamples=4000, seed=0)
    values = np.concatenate(values_seen[1:])  # the first call is the point estimate
    assert result.estimate == pytest.approx(6.5)
    assert set(np.round(values, 9)) == {10.5, -14.0, 6.5}
    assert np.mean(values == 10.5) == pytest.approx(0.25, abs=0.03)
    assert np.mean(np.isclose(values, 6.5)) == pytest.approx(0.5, abs=0.03)
    assert (result.low, result.high) == pytest.approx((-14.0, 10.5))
    # sd of the three-point distribution: mean 2.375, E[x^2] = (110.25 + 196) / 4 + 42.25 / 2
    assert result.sd == pytest.approx(np.sqrt((110.25 + 196) / 4 + 42.25 / 2 - 2.375**2), rel=0.05)


def test_bootstrap_interval_covers_the_mean_and_is_reproducible():
    rng = np.random.default_rng(3)
    returns = rng.normal(2.0, 5.0, size=400)

    def mean_return(counts):
        return counts @ returns / counts.sum(axis=1)

    first = bootstrap(mean_return, 400, n_resamples=1000, seed=11)
    again = bootstrap(mean_return, 400, n_resamples=1000, seed=11)
    assert first == again
    assert first.low < returns.mean() < first.high
    # the bootstrap standard error of a mean is sd / sqrt(N)
    assert first.sd == pytest.approx(returns.std() / np.sqrt(400), rel=0.1)


def test_lower_bound_is_the_fifth_percentile(two_trajectories):
    # resample values -14 (1/4), 6.5 (1/2), 10.5 (1/4): the 5th percentile is -14
    result = bootstrap(lambda counts: wdr(two_trajectories, counts, gamma=GAMMA), 2, n_resamples=2000, seed=1)
    assert result.lower_bound == pytest.approx(-14.0)
    returns = np.random.default_rng(2).normal(size=300)
    mean = bootstrap(lambda counts: counts @ returns / counts.sum(axis=1), 300, n_resamples=2000, seed=3)
    # for a mean: about estimate - 1.645 standard errors
    assert mean.lower_bound == pytest.approx(mean.estimate - 1.645 * mean.sd, abs=0.2 * mean.sd)
    assert mean.low < mean.lower_bound < mean.estimate


def test_model_error_adds_the_refits_spread_in_quadrature_by_hand():
    tested = BootstrapResult(estimate=10.0, low=9.0, high=11.5, sd=0.5, n_resamples=1000, lower_bound=9.2)
    refits = np.array([9.0, 10.0, 11.0])  # sd 1 over 2 degrees of freedom
    t_two_sided, t_one_sided = 4.302653, 2.919986  # Student's t, 2 dof: 97.5th and 95th percentiles
    widened = with_model_error(tested, refits)
    assert widened.estimate == 10.0  # the estimate stays the fit on all training stays
    assert widened.low == pytest.approx(10.0 - np.hypot(1.0, t_two_sided))
    assert widened.high == pytest.approx(10.0 + np.hypot(1.5, t_two_sided))
    assert widened.lower_bound == pytest.approx(10.0 - np.hypot(0.8, t_one_sided))
    assert widened.sd == pytest.approx(np.hypot(0.5, 1.0))
    # refits that agree add nothing; fewer than two cannot estimate a spread
    assert with_model_error(tested, np.full(4, 3.0)) == tested
    assert with_model_error(tested, np.array([12.0])) is tested


def test_model_error_restores_coverage_when_the_model_varies():
    """An estimate = mean of N test values + a model error drawn once per training sample (sd 0.5,
    five times the test mean's): the test-stay bootstrap alone covers the truth rarely, with the
    spread of 4 refits (each a fresh draw of the model error) it covers it about 95% of the time."""
    rng = np.random.default_rng(0)
    n_patients, truth, model_sd = 100, 0.0, 0.5
    covered = {"test stays only": 0, "with refits": 0}
    repeats = 400
    for _ in range(repeats):
        values = rng.normal(truth, 1.0, n_patients)
        model_error, refit_errors = rng.normal(0.0, model_sd), rng.normal(0.0, model_sd, 4)
        tested = bootstrap(
            lambda counts: counts @ values / n_patients + model_error, n_patients, 200, int(rng.integers(1e9))
        )
        refits = values.mean() + refit_errors
        for name, result in (("test stays only", tested), ("with refits", with_model_error(tested, refits))):
            covered[name] += result.low <= truth <= result.high
    assert covered["test stays only"] / repeats < 0.5
    assert 0.9 <= covered["with refits"] / repeats <= 0.995
