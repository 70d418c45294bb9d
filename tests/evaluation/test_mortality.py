"""Return -> mortality maps: the Figure-6 bins on a hand-made curve, its degenerate case, the fitted maps."""

import numpy as np
import pytest

from sepsis_rl.evaluation.mortality import MortalityCurve, estimated_mortality, fit_mortality_curve


def test_bins_and_interpolation_by_hand():
    # bins of width 1 over [-15, 15]: -14.5 -> bin 0 (centre -14.5), 0.1 -> bin 15 (centre 0.5),
    # 14.5 -> bin 29 (centre 14.5); 16 (out of range) is counted in the last bin, -15 in the first
    returns = np.array([-14.5, -14.5, -15.0, 0.1, 0.1, 14.5, 14.5, 16.0])
    died = np.array([1, 1, 0, 1, 0, 0, 0, 0])
    curve = fit_mortality_curve(returns, died)
    assert curve.patients.sum() == 8
    assert curve.patients[[0, 15, 29]].tolist() == [3, 2, 3]
    assert curve.mortality[0] == pytest.approx(2 / 3)
    assert curve.mortality[15] == pytest.approx(0.5)
    assert curve.mortality[29] == 0.0
    assert np.isnan(curve.mortality[1])
    assert curve.estimate(0.5) == pytest.approx(0.5)
    assert curve.estimate(7.5) == pytest.approx(0.25)  # halfway from 0.5 (0.5) to 14.5 (0)
    assert curve.estimate(-7.0) == pytest.approx(2 / 3 + (0.5 - 2 / 3) * 7.5 / 15)
    assert curve.estimate(20.0) == 0.0 and curve.estimate(-20.0) == pytest.approx(2 / 3)


def test_to_dict_marks_empty_bins():
    curve = fit_mortality_curve(np.array([14.9]), np.array([0]))
    payload = curve.to_dict()
    assert len(payload["bin_edges"]) == 31 and len(payload["mortality"]) == 30
    assert payload["mortality"][29] == 0.0 and payload["mortality"][0] is None


def terminal_returns(n=2000, seed=0):
    """+-15 gamma^(T-1) per stay, 13% deaths: what terminal-only rewards give."""
    rng = np.random.default_rng(seed)
    died = rng.random(n) < 0.13
    return 0.99 ** (rng.integers(1, 19, n) - 1) * 15 * (1 - 2 * died), died


def test_terminal_rewards_give_a_degenerate_curve():
    returns, died = terminal_returns()
    assert fit_mortality_curve(returns, died).degenerate
    noisy = returns + np.random.default_rng(1).normal(0, 8, len(returns))
    assert not fit_mortality_curve(noisy, died).degenerate


def test_linear_map_is_calibrated_at_the_mean_return():
    returns, died = terminal_returns()
    # least squares passes through (mean return, observed mortality); the logistic read at the mean does not
    assert estimated_mortality("linear", returns, died, returns.mean())[0] == pytest.approx(died.mean())
    assert estimated_mortality("logistic", returns, died, returns.mean())[0] < died.mean() / 2
    # terminal rewards: a policy that halves deaths (same lengths) is read as half the mortality, up to gamma^(T-1)
    better = np.where(died & (np.arange(len(died)) % 2 == 0), -returns, returns)
    assert estimated_mortality("linear", returns, died, better.mean())[0] == pytest.approx(
        died.mean() / 2, abs=0.01
    )
    assert estimated_mortality("linear", returns, died, 100.0)[0] == 0.0  # clipped to [0, 1]


def test_maps_refit_on_each_resample():
    returns, died = terminal_returns(200)
    returns = returns + np.random.default_rng(2).normal(0, 8, 200)  # not separated: each bin mixes outcomes
    counts = np.ones((3, 200))
    counts[1, died] = 2.0  # deaths drawn twice
    for mapping in ("linear", "logistic", "bins"):
        values = estimated_mortality(mapping, returns, died, np.zeros(3), counts)
        assert values.shape == (3,) and values[0] == pytest.approx(values[2]) and values[1] > values[0]
    assert estimated_mortality("bins", returns, died, [0.0])[0] == pytest.approx(
        fit_mortality_curve(returns, died).estimate(0.0)
    )
    with pytest.raises(ValueError, match="mapping"):
        estimated_mortality("spline", returns, died, [0.0])


def test_a_curve_written_by_to_dict_reads_back_with_its_counts_and_estimates():
    # deaths at -12 and -14, survivors at +13: three stays in three bins
    curve = fit_mortality_curve(np.array([-12.5, -13.5, 13.2]), np.array([1, 1, 0]))
    back = MortalityCurve.from_dict(curve.to_dict())
    np.testing.assert_array_equal(back.patients, curve.patients)
    np.testing.assert_array_equal(back.deaths, curve.deaths)
    assert back.degenerate and back.estimate(0.0) == curve.estimate(0.0)
