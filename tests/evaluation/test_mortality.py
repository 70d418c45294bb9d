"""The Figure-6 return -> mortality mapping on a hand-made curve."""

import numpy as np
import pytest

from sepsis_rl.evaluation.mortality import fit_mortality_curve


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
