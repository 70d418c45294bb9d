"""The cohort simulator: determinism, the hourly format, the closed loop and its calibration."""

import io

import numpy as np
import pandas as pd
import pytest

from pipelines.studies.simulator_report import stay_summary
from sepsis_rl.cohort import simulator
from sepsis_rl.cohort.schema import HOURLY_COLUMNS
from sepsis_rl.cohort.simulator import LAB_PANELS, generate_cohort, rollout
from sepsis_rl.data.schema import FEATURE_COLUMNS, OUTCOME_COLUMNS
from sepsis_rl.errors import UserInputError
from sepsis_rl.features.aggregation import aggregate_to_steps
from sepsis_rl.features.transform import CohortTransform, TransformConfig

CALIBRATION_PATIENTS = 3000


@pytest.fixture(scope="module")
def cohort():
    return generate_cohort(CALIBRATION_PATIENTS, seed=11)


@pytest.fixture(scope="module")
def stays(cohort):
    return stay_summary(cohort)


@pytest.fixture(scope="module")
def reference(cohort):
    """True mortality of each reference policy on the same new patients (seed 12)."""
    return {name: rollout(name, CALIBRATION_PATIENTS, seed=12) for name in simulator.REFERENCE_POLICIES}


@pytest.fixture(scope="module")
def transform(cohort):
    steps = aggregate_to_steps(cohort)
    return CohortTransform.fit(steps, steps["icustayid"].unique(), TransformConfig())


def parquet_bytes(frame):
    buffer = io.BytesIO()
    frame.to_parquet(buffer, index=False)
    return buffer.getvalue()


def test_same_seed_gives_a_byte_identical_cohort():
    first, again, other = generate_cohort(150, 3), generate_cohort(150, 3), generate_cohort(150, 4)
    assert parquet_bytes(first) == parquet_bytes(again)
    assert first.to_csv(index=False) == again.to_csv(index=False)
    assert parquet_bytes(first) != parquet_bytes(other)


def test_hourly_format_follows_the_design(cohort):
    assert list(cohort.columns) == [*HOURLY_COLUMNS, *OUTCOME_COLUMNS]
    assert (
        cohort["icustayid"].is_monotonic_increasing and cohort["icustayid"].nunique() == CALIBRATION_PATIENTS
    )
    hours = cohort.groupby("icustayid")["charttime"].diff().dropna()
    assert (hours == pd.Timedelta(hours=1)).all()
    static = cohort.groupby("icustayid")[
        ["gender", "age", "Weight_kg", "died_in_hosp", "mortality_90d"]
    ].nunique()
    assert (static == 1).all().all()
    assert (cohort["mortality_90d"] >= cohort["died_in_hosp"]).all()
    assert (cohort[["input_hourly", "max_dose_vaso", "output_hourly"]] >= 0).all().all()
    assert cohort[list(FEATURE_COLUMNS)].notna().any().all()


def test_derived_columns_are_computed_like_the_extraction(cohort):
    both = cohort["HR"].notna() & cohort["SysBP"].notna()
    assert np.allclose(
        cohort.loc[both, "Shock_Index"], cohort.loc[both, "HR"] / cohort.loc[both, "SysBP"], atol=2e-3
    )
    fio2 = cohort.groupby("icustayid")["FiO2_1"].ffill()
    measured = cohort["paO2"].notna()
    assert np.allclose(
        cohort.loc[measured, "PaO2_FiO2"], cohort.loc[measured, "paO2"] / fio2[measured], rtol=2e-3
    )
    by_stay = cohort.groupby("icustayid")
    assert np.allclose(cohort["output_total"], by_stay["output_hourly"].cumsum(), rtol=1e-4, atol=0.5)
    balance = by_stay["input_hourly"].cumsum() - by_stay["output_hourly"].cumsum()
    assert np.allclose(cohort["cumulated_balance"], balance, rtol=1e-4, atol=1.0)


def test_labs_are_sparse_every_4_to_24_hours(cohort):
    hour = cohort.groupby("icustayid").cumcount()
    for columns, shortest, longest in LAB_PANELS.values():
        measured = cohort[columns[0]].notna()
        gaps = hour[measured].groupby(cohort.loc[measured, "icustayid"]).diff().dropna()
        assert gaps.min() >= shortest and gaps.max() <= longest
        assert 0.03 < measured.mean() < 0.5
    assert cohort["HR"].notna().mean() > 0.95


def test_stays_last_1_to_18_steps_and_end_by_death_or_discharge(stays):
    steps = (stays["hours"] + 3) // 4
    assert steps.min() >= 1 and steps.max() == 18
    short = steps < 18
    assert 0.2 < short.mean() < 0.8
    assert stays.loc[short, "died"].mean() > 0 and (1 - stays.loc[short, "died"]).mean() > 0
    assert 50 < stays["hours"].mean() < 65  # Table 3: 57.6 (survivors), 58.8 (non-survivors)


def test_cohort_matches_table_3(stays):
    assert abs(stays["died"].mean() - 0.13) < 0.02
    assert abs(stays["age"].mean() - 64) < 2
    assert stays.loc[stays["died"] == 1, "age"].mean() > stays.loc[stays["died"] == 0, "age"].mean() + 3
    assert abs(stays["female"].mean() - 0.44) < 0.03
    assert 70 < stays["weight"].mean() < 85 and 0.08 < stays["readmission"].mean() < 0.2
    assert 0.1 < stays["mechvent"].mean() < 0.5 and 2 < stays["elixhauser"].mean() < 6


def test_physician_rollout_is_the_cohort_generator(cohort, stays):
    same = rollout("physician", CALIBRATION_PATIENTS, seed=11)
    assert same.mortality == stays["died"].mean()
    assert same.mean_steps == pytest.approx(((stays["hours"] + 3) // 4).mean())


def test_treatment_matters_and_the_physician_is_beatable(stays, reference):
    observed = stays["died"].mean()
    mortality = {name: result.mortality for name, result in reference.items()}
    assert abs(mortality["physician"] - observed) <= 0.02
    assert mortality["no-treatment"] >= mortality["physician"] + 0.08
    assert mortality["random"] > mortality["physician"] + 0.01
    assert mortality["oracle"] <= mortality["physician"] - 0.04
    assert (
        reference["oracle"].mean_return
        > reference["physician"].mean_return
        > reference["no-treatment"].mean_return
    )


def test_rollout_result_intervals(reference):
    for result in reference.values():
        low, high = result.mortality_ci
        assert low < result.mortality < high and high - low < 0.05
        assert result.return_ci[0] < result.mean_return < result.return_ci[1]
        assert -15 <= result.mean_return <= 15 and result.mortality_90d >= result.mortality


def test_wilson_interval_on_a_hand_computed_case():
    # 10 of 100, z = 1.96: centre 0.1173, half-width 0.0589 (Wilson 1927)
    low, high = simulator.wilson_interval(10, 100)
    assert low == pytest.approx(0.0552, abs=1e-3) and high == pytest.approx(0.1744, abs=1e-3)


def test_action_mix_is_like_figure_4(transform, cohort):
    table = transform.transform(aggregate_to_steps(cohort))
    share = np.bincount(table["action"], minlength=25) / len(table)
    assert (share > 0).all()  # all 25 actions seen
    no_drug, fluid, vaso = share[0], (table["iv_bin"] > 0).mean(), (table["vaso_bin"] > 0).mean()
    assert no_drug > 0.15 and fluid > 0.5 and vaso < fluid / 2


def test_hand_reward_correlates_with_outcome_imperfectly(transform, cohort):
    table = transform.transform(aggregate_to_steps(cohort))
    shaping = (table["reward_hand"] - table["reward_terminal"]).groupby(table["icustayid"]).sum()
    survived = 1 - table.groupby("icustayid")["died"].first()
    correlation = np.corrcoef(shaping, survived)[0, 1]
    assert 0.1 < correlation < 0.8


class RecordingPolicy:
    """A stand-in Policy: fluid bin 3 when the state's MAP is low, else no drug; keeps every state."""

    n_actions = 25

    def __init__(self, map_index, action_low=15, action_high=0):
        self.map_index, self.action_low, self.action_high, self.seen = map_index, action_low, action_high, []

    def q_values(self, states):
        return None

    def action_probabilities(self, states, temperature=1.0):
        return np.eye(25)[self.greedy_action(states)]

    def greedy_action(self, states):
        self.seen.append(states.copy())
        return np.where(states[:, self.map_index] < -0.5, self.action_low, self.action_high).astype(np.int64)


class ConstantPolicy:
    """Gives action 13 (iv bin 2, vaso bin 3) to every stay; keeps what it is given."""

    n_actions = 25

    def __init__(self, history_steps: int = 0) -> None:
        self.history_steps, self.seen = history_steps, []

    def q_values(self, states):
        return None

    def action_probabilities(self, states, temperature=1.0):
        return np.eye(25)[self.greedy_action(states)]

    def greedy_action(self, states):
        self.seen.append(states.copy())
        return np.full(len(states), 13, dtype=np.int64)


def test_closed_loop_gives_a_policy_with_history_the_steps_before_and_the_actions_it_chose(transform):
    with_history, plain = ConstantPolicy(history_steps=2), ConstantPolicy()
    for policy in (with_history, plain):
        simulator._simulate(8, 5, policy, transform, None)
    width = len(transform.state_columns)
    block = width + 2  # an earlier step: its state and two doses
    for seen, states in zip(with_history.seen, plain.seen):
        assert seen.shape == (len(states), 2 * block + width)
        np.testing.assert_array_equal(seen[:, -width:], states)  # s_t, as a policy without history
    first, third, fourth = with_history.seen[0], with_history.seen[2], with_history.seen[3]
    assert not first[:, : 2 * block].any()  # decision 0: nothing before admission
    # decision 2 reads step 1; before it step 0, treated with action 13; before that nothing
    assert not third[:, :block].any()
    np.testing.assert_array_equal(third[:, 2 * block - 2 : 2 * block], np.tile([0.5, 0.75], (len(third), 1)))
    np.testing.assert_array_equal(fourth[:, block - 2 : block], np.tile([0.5, 0.75], (len(fourth), 1)))


def test_closed_loop_state_is_the_transform_of_the_completed_windows(transform):
    policy = RecordingPolicy(transform.state_columns.index("s_MeanBP"))
    hourly = simulator._simulate(40, 5, policy, transform, None).hourly
    hour = hourly.groupby("icustayid").cumcount()
    for window, states in enumerate(policy.seen[:6]):
        # step 0: the admission hour alone; step t: windows 0..t-1 (hours before 4t)
        seen = hourly[hour < max(4 * window, 1)]
        active = hourly.loc[hour == 4 * window, "icustayid"].unique()
        seen = seen[seen["icustayid"].isin(active)]
        expected = transform.transform(aggregate_to_steps(seen)).groupby("icustayid").tail(1)
        columns = transform.state_columns
        if window == 0:  # decided at the start of hour 0: that hour's urine is not charted yet
            urine = ("s_output_total", "s_cumulated_balance", "s_urine_output", "s_sofa")
            columns = [c for c in columns if c not in urine]
        index = [transform.state_columns.index(c) for c in columns]
        assert np.allclose(states[:, index], expected[columns].to_numpy(np.float32), atol=1e-4)


@pytest.mark.parametrize("history", [0, 2])
def test_inputs_kept_window_by_window_are_those_of_the_whole_chart(transform, history):
    """LatestInputs aggregates each window once and carries features forward itself; at every
    window it must give exactly what latest_inputs computes from the chart so far."""
    loop, rng = simulator.ClosedLoop(60, seed=5), np.random.default_rng(0)
    kept = simulator.LatestInputs(transform, transform.state_columns, history)
    in_icu = []
    while not loop.finished:
        view = loop.view()
        expected = simulator.latest_inputs(view.history(), transform, transform.state_columns, history)[1]
        np.testing.assert_array_equal(kept(view), expected)
        in_icu.append(view.stay_index.size)
        loop.treat(rng.uniform(0, 600, in_icu[-1]), rng.choice([0.0, 0.1, 0.6], in_icu[-1]))
    assert len(in_icu) > 6 and in_icu[-1] < in_icu[0]  # stays left on the way: their rows dropped


def test_closed_loop_gives_the_bins_median_doses_and_shares_the_patients(transform):
    always_nothing = RecordingPolicy(0, action_low=0, action_high=0)
    assert (
        rollout(always_nothing, 300, 8, transform=transform).mortality
        == rollout("no-treatment", 300, 8).mortality
    )
    policy = RecordingPolicy(transform.state_columns.index("s_MeanBP"), action_low=17, action_high=0)
    hourly = simulator._simulate(60, 8, policy, transform, None).hourly
    given = aggregate_to_steps(hourly)
    given = given[given["step"] < given.groupby("icustayid")["step"].transform("max")]  # whole windows only
    fluid, vaso = given["iv_fluid"].to_numpy(), given["vaso_dose"].to_numpy()
    assert np.all((fluid == 0) | np.isclose(fluid, transform.iv_bin_median[3], atol=0.1))
    assert np.all((vaso == 0) | np.isclose(vaso, transform.vaso_bin_median[2], atol=1e-3))
    assert (fluid > 0).any() and (fluid == 0).any()


def test_bad_input_is_a_user_error(transform):
    for bad_patients in (0, -5, 2.5, True):
        with pytest.raises(UserInputError, match="^patients: "):
            generate_cohort(bad_patients, 0)
    with pytest.raises(UserInputError, match="^seed: "):
        rollout("physician", 10, -1)
    with pytest.raises(UserInputError, match="^policy: "):
        rollout("clinician", 10, 0)
    with pytest.raises(UserInputError, match="transform"):
        rollout(RecordingPolicy(0), 10, 0)
    with pytest.raises(UserInputError, match="^gamma: "):
        rollout("random", 10, 0, gamma=1.5)


def test_sampled_actions_follow_the_distribution_and_are_seeded(transform):
    policy = RecordingPolicy(transform.state_columns.index("s_MeanBP"))
    # a one-hot distribution of the greedy action samples exactly the greedy rollout
    greedy = rollout(policy, 200, 9, transform=transform)
    one_hot = rollout(policy, 200, 9, transform=transform, action_distribution=policy.action_probabilities)
    assert one_hot == greedy
    # half no drug, half fluid bin 3: each window's draw follows the probabilities, and one seed repeats
    half = np.zeros(25)
    half[[0, 15]] = 0.5

    def coin(states):
        return np.tile(half, (len(states), 1))

    hourly = simulator._simulate(400, 9, policy, transform, None, coin).hourly
    given = aggregate_to_steps(hourly)
    fluid_share = (given["iv_fluid"] > 0).mean()
    assert 0.4 < fluid_share < 0.6
    assert rollout(policy, 200, 9, transform=transform, action_distribution=coin) == rollout(
        policy, 200, 9, transform=transform, action_distribution=coin
    )
    with pytest.raises(UserInputError, match="action distribution"):
        rollout(
            policy, 20, 9, transform=transform, action_distribution=lambda states: np.zeros((len(states), 25))
        )
    with pytest.raises(UserInputError, match="learned policy only"):
        rollout("physician", 20, 9, action_distribution=coin)
