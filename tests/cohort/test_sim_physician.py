"""Who treats: the physician responds sensibly, the oracle uses the hidden state, the bins match."""

import numpy as np

from sepsis_rl.actions import N_ACTIONS
from sepsis_rl.cohort import physiology
from sepsis_rl.cohort.physician import (
    DEFAULT_IV_BIN_MEDIAN,
    DEFAULT_VASO_BIN_MEDIAN,
    NoTreatment,
    Oracle,
    Physician,
    RandomTreatment,
    WindowView,
)
from sepsis_rl.cohort.simulator import generate_cohort
from sepsis_rl.features.aggregation import aggregate_to_steps
from sepsis_rl.features.transform import CohortTransform, TransformConfig


def view_of(n, mean_bp, lactate=2.0, state=None, seed=0, previous_vaso=0.0):
    rng = np.random.default_rng(seed)
    patients = physiology.sample_patients(n, rng)
    state = state if state is not None else physiology.initial_state(patients, rng)
    full = lambda value: np.full(n, value, dtype=float)
    return WindowView(
        step=1,
        stay_index=np.arange(n),
        patients=patients,
        state=state,
        recent={"MeanBP": full(mean_bp), "output_hourly": patients.weight_kg * 0.5},
        last_known={
            "Arterial_lactate": full(lactate),
            "cumulated_balance": full(500.0),
            "PaO2_FiO2": full(300.0),
        },
        previous_fluid_ml=full(0.0),
        previous_vaso_dose=full(previous_vaso),
        history=lambda: None,
    )


def test_physician_treats_hypotension_and_high_lactate_more():
    n = 4000
    low_fluid, low_vaso = Physician(n, np.random.default_rng(1)).doses(view_of(n, mean_bp=52.0))
    high_fluid, high_vaso = Physician(n, np.random.default_rng(1)).doses(view_of(n, mean_bp=85.0))
    assert (low_fluid > 100).mean() > (high_fluid > 100).mean() + 0.2
    assert (low_vaso > 0).mean() > (high_vaso > 0).mean() + 0.1
    acidotic, _ = Physician(n, np.random.default_rng(1)).doses(view_of(n, mean_bp=70.0, lactate=6.0))
    calm, _ = Physician(n, np.random.default_rng(1)).doses(view_of(n, mean_bp=70.0, lactate=1.0))
    assert acidotic.mean() > calm.mean()


def test_physician_titrates_and_weans_vasopressors():
    n = 4000
    _, hypotensive = Physician(n, np.random.default_rng(2)).doses(view_of(n, 55.0, previous_vaso=0.2))
    _, hypertensive = Physician(n, np.random.default_rng(2)).doses(view_of(n, 90.0, previous_vaso=0.2))
    assert np.median(hypotensive[hypotensive > 0]) > 0.2 > np.median(hypertensive[hypertensive > 0])
    assert (hypertensive == 0).mean() > (hypotensive == 0).mean()


def test_physician_cannot_see_fluid_responsiveness():
    n = 3000
    view = view_of(n, mean_bp=55.0)
    responders = Physician(n, np.random.default_rng(3)).doses(view)[0]
    swapped = view.patients.__class__(
        **{**view.patients.__dict__, "fluid_response": view.patients.fluid_response[::-1]}
    )
    view_swapped = WindowView(**{**view.__dict__, "patients": swapped})
    assert np.array_equal(responders, Physician(n, np.random.default_rng(3)).doses(view_swapped)[0])


def test_reference_policies_give_bin_medians():
    view = view_of(5000, 60.0)
    fluid, vaso = RandomTreatment(
        DEFAULT_IV_BIN_MEDIAN, DEFAULT_VASO_BIN_MEDIAN, np.random.default_rng(4)
    ).doses(view)
    action = 5 * np.searchsorted(DEFAULT_IV_BIN_MEDIAN, fluid) + np.searchsorted(
        DEFAULT_VASO_BIN_MEDIAN, vaso
    )
    counts = np.bincount(action, minlength=N_ACTIONS)
    assert counts.min() > 120 and counts.max() < 280  # uniform: 200 each
    assert all((dose == 0).all() for dose in NoTreatment().doses(view))


def test_oracle_fills_the_empty_and_squeezes_the_vasoplegic():
    patients = physiology.sample_patients(2, np.random.default_rng(5))
    patients = patients.__class__(
        **{**patients.__dict__, "fluid_response": np.ones(2), "frailty": np.zeros(2)}
    )
    damage = np.full((6, 2), 0.5)
    state = physiology.HiddenState(
        volume=np.array([-2.0, 1.5]),
        oedema=np.array([0.0, 3.0]),
        infection=np.array([0.1, 2.5]),
        damage=damage,
        lab_damage=damage.copy(),
        lactate=np.array([3.0, 3.0]),
        mechvent=np.zeros(2, dtype=bool),
        cumulative_fluid_ml=np.zeros(2),
        cumulative_urine_ml=np.zeros(2),
    )
    view = WindowView(
        step=1,
        stay_index=np.arange(2),
        patients=patients,
        state=state,
        recent={},
        last_known={},
        previous_fluid_ml=np.zeros(2),
        previous_vaso_dose=np.zeros(2),
        history=lambda: None,
    )
    fluid, vaso = Oracle(DEFAULT_IV_BIN_MEDIAN, DEFAULT_VASO_BIN_MEDIAN).doses(view)
    assert fluid[0] >= DEFAULT_IV_BIN_MEDIAN[3]  # hypovolaemic: fluid
    assert vaso[1] > 0 and fluid[1] < fluid[0]  # full and vasodilated: vasopressor, less fluid


def test_default_bin_medians_match_the_physicians_doses():
    steps = aggregate_to_steps(generate_cohort(2000, seed=21))
    fitted = CohortTransform.fit(steps, steps["icustayid"].unique(), TransformConfig())
    assert np.allclose(fitted.iv_bin_median[1:], DEFAULT_IV_BIN_MEDIAN[1:], rtol=0.25)
    assert np.allclose(fitted.vaso_bin_median[1:], DEFAULT_VASO_BIN_MEDIAN[1:], rtol=0.25)
