import numpy as np
import pandas as pd

from sepsis_rl.features.aggregation import aggregate_to_steps, blocs_to_steps, step_start_times
from tests.features.cohort_fixture import hourly_stay


def test_four_hour_means_sums_and_maxima_by_hand():
    hourly = hourly_stay(
        1,
        [0, 1, 2, 3, 4, 7],
        HR=[80, 90, np.nan, 110, 120, 60],
        input_hourly=[0, 100, 50, np.nan, 25, 0],
        max_dose_vaso=[0, 0.05, 0.2, 0.1, np.nan, 0.02],
        output_hourly=[10, 20, 30, 40, np.nan, np.nan],
    )
    steps = aggregate_to_steps(hourly)
    assert steps["step"].tolist() == [0, 1]
    assert steps["HR"].tolist() == [(80 + 90 + 110) / 3, (120 + 60) / 2]
    assert steps["iv_fluid"].tolist() == [150.0, 25.0]  # a missing dose is no drug
    assert steps["vaso_dose"].tolist() == [0.2, 0.02]
    assert steps["urine_output"].iloc[0] == 100.0
    assert np.isnan(steps["urine_output"].iloc[1])  # none charted: unknown, not zero
    assert steps["died_in_hosp"].tolist() == [0.0, 0.0]


def test_windows_start_at_the_stays_first_charttime_and_stop_at_72_hours():
    hourly = hourly_stay(7, [0, 3, 4, 71, 72, 100], HR=[1, 2, 3, 4, 5, 6])
    hourly["charttime"] += pd.Timedelta(minutes=30)
    steps = aggregate_to_steps(hourly)
    assert steps["step"].tolist() == list(range(18))
    assert steps["HR"].iloc[0] == 1.5 and steps["HR"].iloc[1] == 3 and steps["HR"].iloc[17] == 4


def test_empty_steps_carry_the_last_value_forward_but_never_across_stays():
    first = hourly_stay(1, [0, 13], HR=[70, 90], Arterial_lactate=[2.0, np.nan], input_hourly=[100, 0])
    second = hourly_stay(2, [0], HR=[50], Arterial_lactate=[np.nan])
    steps = aggregate_to_steps(pd.concat([second, first], ignore_index=True))
    assert steps[["icustayid", "step"]].values.tolist() == [[1, 0], [1, 1], [1, 2], [1, 3], [2, 0]]
    assert steps["HR"].tolist() == [70, 70, 70, 90, 50]
    assert steps["Arterial_lactate"].tolist()[:4] == [2.0, 2.0, 2.0, 2.0]
    assert np.isnan(steps["Arterial_lactate"].iloc[4])  # stay 2 never had one: left for imputation
    assert steps["iv_fluid"].tolist() == [100, 0, 0, 0, 0]


def test_a_charting_error_is_clipped_before_it_enters_the_mean():
    steps = aggregate_to_steps(hourly_stay(1, 4, HR=[80, 80, 80, 9999]))
    assert steps["HR"].iloc[0] == (80 * 3 + 300) / 4


def test_mimictable_blocs_become_steps_from_the_first_bloc():
    table = hourly_stay(5, 3, HR=[70, 80, 90]).drop(columns=["input_hourly", "output_hourly"])
    table["bloc"] = [2, 3, 5]
    table["input_4hourly"] = [100, np.nan, 300]
    table["output_4hourly"] = [400, 300, 200]
    steps = blocs_to_steps(table)
    assert steps["step"].tolist() == [0, 1, 2, 3]
    assert steps["HR"].tolist() == [70, 80, 80, 90]
    assert steps["iv_fluid"].tolist() == [100, 0, 0, 300]


def test_a_step_starts_4_hours_per_step_after_the_stays_first_charttime():
    cohort = pd.DataFrame(
        {
            "icustayid": [1, 1, 2],
            "charttime": pd.to_datetime(["2150-01-01 08:30", "2150-01-01 09:30", "2150-02-01 00:00"]),
        }
    )
    steps = pd.DataFrame({"icustayid": [1, 1, 2], "step": [0, 2, 1]}, index=[5, 6, 7])
    starts = step_start_times(cohort, steps, epoch_seconds=False)
    assert starts.index.tolist() == [5, 6, 7]
    assert (
        starts.tolist()
        == pd.to_datetime(["2150-01-01 08:30", "2150-01-01 16:30", "2150-02-01 04:00"]).tolist()
    )
    epoch = pd.DataFrame({"icustayid": [1, 1], "charttime": [14_400, 28_800]})  # mimictable: seconds
    starts = step_start_times(epoch, pd.DataFrame({"icustayid": [1], "step": [3]}), epoch_seconds=True)
    assert starts.tolist() == [pd.Timestamp("1970-01-01 16:00", tz="UTC")]
