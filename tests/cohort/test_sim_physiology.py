"""The hidden physiology: equations on hand-computed cases and the treatment effects it must have."""

import numpy as np

from sepsis_rl.cohort import physiology
from sepsis_rl.cohort.physiology import CARDIOVASCULAR, RENAL, RESPIRATORY, HiddenState, HourNoise, Patients


def make_patients(n=1, **overrides):
    values = dict(
        female=np.zeros(n, dtype=np.int64),
        age=np.full(n, 64.0),
        weight_kg=np.full(n, 80.0),
        elixhauser=np.full(n, 4),
        re_admission=np.zeros(n, dtype=np.int64),
        frailty=np.zeros(n),
        fluid_response=np.ones(n),
        vaso_sensitivity=np.ones(n),
        capillary_leak=np.full(n, 0.05),
        infection_clearance=np.full(n, 0.02),
        baseline_creatinine=np.full(n, 0.9),
        baseline_haemoglobin=np.full(n, 11.5),
        pulse_pressure=np.full(n, 50.0),
    )
    values.update(
        {
            key: np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
            for key, value in overrides.items()
        }
    )
    return Patients(**values)


def make_state(n=1, volume=0.0, infection=0.0, damage=0.0, oedema=0.0, lactate=1.0):
    damage = np.full((len(physiology.ORGANS), n), damage)
    return HiddenState(
        volume=np.full(n, volume, dtype=float),
        oedema=np.full(n, oedema, dtype=float),
        infection=np.full(n, infection, dtype=float),
        damage=damage,
        lab_damage=damage.copy(),
        lactate=np.full(n, lactate, dtype=float),
        mechvent=np.zeros(n, dtype=bool),
        cumulative_fluid_ml=np.zeros(n),
        cumulative_urine_ml=np.zeros(n),
    )


def run_hours(state, patients, hours, fluid_ml=0.0, vaso=0.0):
    n = patients.n
    for _ in range(hours):
        state, _ = physiology.step_hour(
            state, patients, np.full(n, fluid_ml), np.full(n, vaso), HourNoise.zero(n)
        )
    return state


def test_mean_arterial_pressure_on_hand_computed_cases():
    patients = make_patients()
    # (P2) V = -1 -> P = 1/2; (P4) MAP = 35 + 60 * 0.5 * 1 * 1 = 65
    assert np.isclose(physiology.mean_arterial_pressure(make_state(volume=-1.0), patients, np.zeros(1)), 65.0)
    # (P1) I = 0.6 -> S = 0.5; tone = 1 - 0.6 * 0.5 = 0.7 -> MAP = 35 + 60 * 0.5 * 0.7 = 56
    state = make_state(volume=-1.0, infection=0.6)
    assert np.isclose(physiology.mean_arterial_pressure(state, patients, np.zeros(1)), 56.0)
    # (P3) d = 0.15 -> E = 0.5; tone = 0.7 + 0.225 -> MAP = 35 + 30 * 0.925
    assert np.isclose(physiology.mean_arterial_pressure(state, patients, np.full(1, 0.15)), 35 + 30 * 0.925)
    # (P5) MAP 55 and full preload: H = (65 - 55) / 20
    assert np.isclose(physiology.hypoperfusion(np.array([55.0]), np.array([3.0])), 0.5)


def test_vasopressor_has_diminishing_returns():
    state, patients = make_state(volume=-0.5, infection=1.0), make_patients()
    doses = np.array([0.0, 0.1, 0.2, 0.4, 0.8])
    pressures = [physiology.mean_arterial_pressure(state, patients, np.full(1, d))[0] for d in doses]
    gains = np.diff(pressures) / np.diff(doses)
    assert np.all(gains > 0) and np.all(np.diff(gains) < 0)


def test_fluids_help_the_hypovolaemic_and_harm_the_overloaded():
    patients = make_patients()
    dry = make_state(volume=-2.0, infection=0.5)
    filled, untreated = run_hours(dry, patients, 8, fluid_ml=250.0), run_hours(dry, patients, 8)
    assert filled.total_damage[0] < untreated.total_damage[0]
    assert physiology.mean_arterial_pressure(
        filled, patients, np.zeros(1)
    ) > physiology.mean_arterial_pressure(untreated, patients, np.zeros(1))
    wet = make_state(volume=1.5, oedema=2.5, infection=0.2)
    flooded, left = run_hours(wet, patients, 8, fluid_ml=250.0), run_hours(wet, patients, 8)
    assert flooded.damage[RESPIRATORY, 0] > left.damage[RESPIRATORY, 0]
    rng = np.random.default_rng(0)
    pf = lambda s: np.mean(
        [
            physiology.observe(s, patients, np.zeros(1), rng)["paO2"]
            / physiology.observe(s, patients, np.zeros(1), rng)["FiO2_1"]
            for _ in range(200)
        ]
    )
    assert pf(run_hours(flooded, patients, 12)) < pf(run_hours(left, patients, 12))


def test_high_vasopressor_doses_harm():
    patients = make_patients()
    state = make_state(volume=0.0, infection=0.3)
    moderate, high = run_hours(state, patients, 8, vaso=0.1), run_hours(state, patients, 8, vaso=1.0)
    assert high.damage[CARDIOVASCULAR, 0] > moderate.damage[CARDIOVASCULAR, 0]
    assert high.lactate[0] > moderate.lactate[0] + 1.0


def test_doing_nothing_lets_shock_progress():
    patients = make_patients(capillary_leak=0.08, infection_clearance=0.0)
    state = make_state(volume=-1.0, infection=1.0, damage=0.5)
    later = run_hours(state, patients, 24)
    assert later.volume[0] < state.volume[0]
    assert later.total_damage[0] > state.total_damage[0] + 1.0
    assert physiology.death_hazard(later, patients)[0] > 2 * physiology.death_hazard(state, patients)[0]


def test_damage_surfaces_in_the_labs_hours_later():
    """Delayed credit: a few hours of shock raise renal damage at once, creatinine only later."""
    patients = make_patients()
    shocked = run_hours(make_state(volume=-2.5, infection=1.0), patients, 4)
    recovered_1h = run_hours(shocked, patients, 1, fluid_ml=0.0)
    gap_now = shocked.damage[RENAL, 0] - shocked.lab_damage[RENAL, 0]
    assert gap_now > 0.05
    later = run_hours(shocked, patients, 24, fluid_ml=300.0)
    assert later.lab_damage[RENAL, 0] > recovered_1h.lab_damage[RENAL, 0]
    # the death hazard (P14) reads the damage, not the current pressure: it stays up after the MAP recovers
    assert physiology.mean_arterial_pressure(later, patients, np.zeros(1))[0] > 65
    assert physiology.death_hazard(later, patients)[0] > physiology.death_hazard(make_state(), patients)[0]


def test_step_is_vectorised_patient_by_patient_identical():
    rng = np.random.default_rng(1)
    patients = physiology.sample_patients(50, rng)
    state = physiology.initial_state(patients, rng)
    fluid, vaso = rng.uniform(0, 300, 50), rng.uniform(0, 0.5, 50)
    noise = HourNoise.draw(50, rng)
    together, urine = physiology.step_hour(state, patients, fluid, vaso, noise)
    for i in (0, 17, 49):
        index = np.array([i])
        alone, urine_alone = physiology.step_hour(
            physiology.take(state, index),
            physiology.take(patients, index),
            fluid[index],
            vaso[index],
            physiology.take(noise, index),
        )
        assert np.allclose(alone.damage[:, 0], together.damage[:, i]) and np.isclose(urine_alone[0], urine[i])


def test_patients_have_table_3_marginals():
    patients = physiology.sample_patients(20000, np.random.default_rng(2))
    assert abs(patients.age.mean() - 64) < 1.5
    assert abs(patients.female.mean() - 0.44) < 0.015
    assert 70 < patients.weight_kg.mean() < 85
    assert 0.08 < patients.re_admission.mean() < 0.18
    assert 2 < patients.elixhauser.mean() < 6
