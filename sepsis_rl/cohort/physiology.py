"""Hidden physiology of a septic patient and its hourly dynamics, vectorised across patients.

Every function works on arrays of N patients at once (no per-patient loop). The model is small
and deliberately mechanistic, so that treatment matters in the ways the clinical literature says:

  (P1) vasoplegia          S = I / (I + 0.6)                      infection burden I dilates vessels
  (P2) preload             P = 1 / (1 + exp(-(V + 1) / 0.7))      Frank-Starling: flat once V > ~1 L
  (P3) vasopressor effect  E = s_vaso * d / (d + 0.15)            diminishing returns in dose d
  (P4) mean art. pressure  MAP = 35 + 60 * P * C * clip(1 - 0.6 S + 0.45 E, 0.2, 1.5),
                           cardiac function C = 1 - 0.12 D_cardio
  (P5) hypoperfusion       H = clip((65 - MAP) / 20 + 2 max(0.45 - P, 0), 0, 2): low pressure or low
                           flow (a pressor lifts MAP in an empty patient, not the flow)
  (P6) infection           I' = I * exp(-k_clear) + noise         k_clear is hidden, some patients worsen
  (P7) volume              V' = V + min(0.6 r_fluid, 1) fluid_L - leak * I + 0.03 - urine_L
                           r_fluid (fluid responsiveness) and leak are hidden per patient;
                           0.03 L/h of uncharted intake (oral, drugs, line flushes)
  (P8) urine               u = w * 1.1 * clip((MAP - 50) / 25, 0, 1.2) * (1 - D_renal / 5) * P
                           + overload diuresis
  (P9) organ damage        D_k' = D_k + exp(frailty) a_k H + b_k I - recovery_k D_k [H == 0]
  (P10) fluid overload     O' = O + (1 - min(0.6 r_fluid, 1)) fluid_L + leak * I - 0.02: the fluid that does
                           not stay in the vessels; D_resp' += 0.05 * max(O - 1.5, 0): oxygenation falls
  (P11) vasopressor harm   D_cardio' += 0.3 * max(d - 0.15, 0)   and lactate rises (ischaemia)
  (P12) lactate            L' = L + 0.5 H + 1.5 max(d - 0.15, 0) - 0.12 (L - 1) (1 - D_hepatic / 6)
  (P13) what labs show     D_lab' = D_lab + (D - D_lab) / tau_k   damage surfaces hours later
  (P14) death hazard/hour  exp(-10.6 + 0.42 sum_k D_k + 0.15 max(L - 2, 0) + frailty)
  (P15) after the stay     P(death) = sigmoid(-5.5 + 0.5 sum_k D_k + 0.2 I + frailty)
  (P16) within 90 days     P(later death) = sigmoid(-5 + 0.25 sum_k D_k + 1.2 frailty)

Damage D_k is on the SOFA scale (0..4 per organ). Doses: fluid in mL per hour, vasopressor in
mcg/kg/min norepinephrine equivalent. Observations in raw MIMIC units come from `observe`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

ORGANS = ("renal", "hepatic", "coagulation", "respiratory", "neurological", "cardiovascular")
RENAL, HEPATIC, COAGULATION, RESPIRATORY, NEUROLOGICAL, CARDIOVASCULAR = range(len(ORGANS))
# (P9) damage per hour of hypoperfusion (a_k), per unit infection (b_k), recovery rate when perfused
DAMAGE_PER_HYPOPERFUSION = np.array([0.030, 0.012, 0.010, 0.010, 0.012, 0.030])[:, None]
DAMAGE_PER_INFECTION = np.array([0.004, 0.003, 0.006, 0.006, 0.002, 0.002])[:, None]
RECOVERY_PER_HOUR = np.array([0.012, 0.008, 0.012, 0.012, 0.020, 0.024])[:, None]
# (P13) hours for a lab to catch up with the organ's damage (creatinine, bilirubin, platelets, ...)
LAB_LAG_HOURS = np.array([12.0, 18.0, 12.0, 2.0, 2.0, 2.0])[:, None]


@dataclass(frozen=True)
class Patients:
    """Static covariates (observed) and hidden traits of N patients, one array each."""

    female: np.ndarray  # 0/1
    age: np.ndarray  # years
    weight_kg: np.ndarray
    elixhauser: np.ndarray  # comorbidity count
    re_admission: np.ndarray  # 0/1
    frailty: np.ndarray  # hidden: log-hazard shift from age, comorbidity, readmission
    fluid_response: np.ndarray  # hidden: r_fluid of (P7)
    vaso_sensitivity: np.ndarray  # hidden: s_vaso of (P3)
    capillary_leak: np.ndarray  # hidden: leak of (P7), L/h per unit infection
    infection_clearance: np.ndarray  # hidden: k_clear of (P6), per hour
    baseline_creatinine: np.ndarray  # mg/dL before sepsis
    baseline_haemoglobin: np.ndarray  # g/dL
    pulse_pressure: np.ndarray  # mmHg

    @property
    def n(self) -> int:
        return self.age.shape[0]


@dataclass(frozen=True)
class HiddenState:
    """What the simulator knows and nobody observes directly, for N patients."""

    volume: np.ndarray  # V: litres relative to euvolaemia (negative: hypovolaemic)
    oedema: np.ndarray  # O: litres of fluid outside the vessels beyond normal
    infection: np.ndarray  # I >= 0
    damage: np.ndarray  # D: [6, N] on the SOFA scale, ORGANS order
    lab_damage: np.ndarray  # D_lab: [6, N] the lagged damage that labs show (P13)
    lactate: np.ndarray  # mmol/L
    mechvent: np.ndarray  # bool, on the ventilator
    cumulative_fluid_ml: np.ndarray
    cumulative_urine_ml: np.ndarray

    @property
    def total_damage(self) -> np.ndarray:
        return self.damage.sum(axis=0)


def take(record: Patients | HiddenState, index: np.ndarray) -> Patients | HiddenState:
    """The same record for the patients at `index` (patient axis is the last one)."""
    return replace(record, **{f.name: getattr(record, f.name)[..., index] for f in fields(record)})


def sample_patients(n: int, rng: np.random.Generator) -> Patients:
    """Static covariates with the marginals of the paper's Table 3 (age ~64, ~44% female)."""
    age = np.clip(rng.normal(64.5, 16.0, n), 18, 95)
    female = (rng.random(n) < 0.44).astype(np.int64)
    weight = np.clip(rng.lognormal(np.log(78.0), 0.25, n) - 6.0 * female, 35, 200)
    elixhauser = np.minimum(rng.poisson(1.0 + 3.0 * (age / 64.0) ** 1.5 * rng.gamma(2.0, 0.5, n)), 20)
    re_admission = (rng.random(n) < 0.13).astype(np.int64)
    frailty = 0.02 * (age - 64) + 0.07 * (elixhauser - 4) + 0.25 * re_admission + 0.12 * female
    return Patients(
        female=female,
        age=age,
        weight_kg=weight,
        elixhauser=elixhauser.astype(np.int64),
        re_admission=re_admission,
        frailty=frailty,
        fluid_response=rng.lognormal(np.log(0.9), 0.6, n),
        vaso_sensitivity=rng.lognormal(np.log(1.0), 0.35, n),
        capillary_leak=rng.lognormal(np.log(0.05), 0.4, n),
        infection_clearance=rng.normal(0.025, 0.02, n),
        baseline_creatinine=rng.lognormal(np.log(0.9), 0.3, n) * (1 - 0.15 * female),
        baseline_haemoglobin=rng.normal(11.5, 1.6, n) - 0.8 * female,
        pulse_pressure=np.clip(rng.normal(50.0, 10.0, n) + 0.2 * (age - 64), 25, 90),
    )


def initial_state(patients: Patients, rng: np.random.Generator) -> HiddenState:
    """State at ICU admission: hypovolaemic on average, a spread of infection and organ damage."""
    n = patients.n
    severity = rng.normal(0.0, 1.0, n)
    damage = rng.gamma(1.1, 0.45, (len(ORGANS), n)) * np.exp(0.45 * severity)
    damage = np.clip(damage, 0.0, 4.0)
    infection = rng.gamma(1.2, 0.45, n) * np.exp(0.3 * severity)
    lactate = np.clip(1.0 + rng.gamma(1.3, 0.9, n) * np.exp(0.3 * severity), 0.5, 15)
    return HiddenState(
        volume=rng.normal(-0.3, 0.8, n) - 0.3 * severity,
        oedema=np.clip(rng.normal(0.5, 0.5, n), 0.0, None),
        infection=infection,
        damage=damage,
        lab_damage=damage.copy(),
        lactate=lactate,
        mechvent=(damage[RESPIRATORY] + 0.5 * damage[NEUROLOGICAL] + rng.normal(0, 0.5, n)) > 1.6,
        cumulative_fluid_ml=np.zeros(n),
        cumulative_urine_ml=np.zeros(n),
    )


def preload(volume: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-(volume + 1.0) / 0.7))  # (P2)


def mean_arterial_pressure(state: HiddenState, patients: Patients, vaso_dose: np.ndarray) -> np.ndarray:
    vasoplegia = state.infection / (state.infection + 0.6)  # (P1)
    vaso_effect = patients.vaso_sensitivity * vaso_dose / (vaso_dose + 0.15)  # (P3)
    cardiac = 1.0 - 0.12 * state.damage[CARDIOVASCULAR]
    tone = np.clip(1.0 - 0.6 * vasoplegia + 0.45 * vaso_effect, 0.2, 1.5)
    return 35.0 + 60.0 * preload(state.volume) * cardiac * tone  # (P4)


def hypoperfusion(mean_bp: np.ndarray, volume: np.ndarray) -> np.ndarray:
    return np.clip((65.0 - mean_bp) / 20.0 + 2.0 * np.maximum(0.45 - preload(volume), 0.0), 0.0, 2.0)  # (P5)


@dataclass(frozen=True)
class HourNoise:
    """Process noise of one hour for N patients (drawn once so every policy sees the same)."""

    infection: np.ndarray
    volume: np.ndarray
    lactate: np.ndarray
    intubate: np.ndarray  # uniform draws
    extubate: np.ndarray

    @classmethod
    def draw(cls, n: int, rng: np.random.Generator) -> HourNoise:
        return cls(
            rng.normal(0, 1, n), rng.normal(0, 1, n), rng.normal(0, 1, n), rng.random(n), rng.random(n)
        )

    @classmethod
    def zero(cls, n: int) -> HourNoise:
        """No process noise and no change of ventilation (the oracle's deterministic look-ahead)."""
        return cls(np.zeros(n), np.zeros(n), np.zeros(n), np.ones(n), np.ones(n))


def step_hour(
    state: HiddenState,
    patients: Patients,
    fluid_ml: np.ndarray,
    vaso_dose: np.ndarray,
    noise: HourNoise,
) -> tuple[HiddenState, np.ndarray]:
    """One hour under the given doses: the next hidden state and the hour's urine (mL)."""
    mean_bp = mean_arterial_pressure(state, patients, vaso_dose)
    low_flow = hypoperfusion(mean_bp, state.volume)
    renal_flow = np.clip((mean_bp - 50.0) / 25.0, 0.0, 1.2) * preload(state.volume)
    diuresis = 120.0 * np.clip(state.volume - 1.0, 0.0, 3.0) * (1 - state.damage[RENAL] / 4)
    urine_ml = patients.weight_kg * 1.1 * renal_flow * (1.0 - state.damage[RENAL] / 5.0) + diuresis  # (P8)
    urine_ml = np.maximum(urine_ml, 0.0)

    retained = np.minimum(0.6 * patients.fluid_response, 1.0)  # share of the fluid that stays in the vessels
    infection = np.maximum(
        state.infection * np.exp(-patients.infection_clearance) + 0.01 * noise.infection, 0.0
    )  # (P6)
    volume = (
        state.volume
        + retained * fluid_ml / 1000.0
        - patients.capillary_leak * state.infection
        + 0.03
        - urine_ml / 1000.0
        + 0.03 * noise.volume
    )  # (P7)
    perfused = low_flow == 0.0
    damage = (
        state.damage
        + np.exp(patients.frailty)[None] * DAMAGE_PER_HYPOPERFUSION * low_flow[None]
        + DAMAGE_PER_INFECTION * state.infection[None]
        - RECOVERY_PER_HOUR * state.damage * perfused[None]
    )  # (P9)
    oedema = np.maximum(
        state.oedema
        + (1.0 - retained) * fluid_ml / 1000.0
        + patients.capillary_leak * state.infection
        - 0.02,
        0.0,
    )  # (P10)
    damage[RESPIRATORY] += 0.05 * np.maximum(state.oedema - 1.5, 0.0)
    vaso_excess = np.maximum(vaso_dose - 0.15, 0.0)
    damage[CARDIOVASCULAR] += 0.3 * vaso_excess  # (P11)
    damage = np.clip(damage, 0.0, 4.0)
    lactate = np.clip(
        state.lactate
        + 0.5 * low_flow
        + 1.5 * vaso_excess
        - 0.12 * (state.lactate - 1.0) * (1.0 - state.damage[HEPATIC] / 6.0)
        + 0.05 * noise.lactate,
        0.4,
        25.0,
    )  # (P12)
    lab_damage = state.lab_damage + (state.damage - state.lab_damage) / LAB_LAG_HOURS  # (P13)
    respiratory = damage[RESPIRATORY] + 0.5 * damage[NEUROLOGICAL]
    mechvent = np.where(
        state.mechvent,
        ~((respiratory < 1.2) & (noise.extubate < 0.06)),
        (respiratory > 2.2) & (noise.intubate < 0.15),
    )
    next_state = HiddenState(
        volume=volume,
        oedema=oedema,
        infection=infection,
        damage=damage,
        lab_damage=lab_damage,
        lactate=lactate,
        mechvent=mechvent,
        cumulative_fluid_ml=state.cumulative_fluid_ml + fluid_ml,
        cumulative_urine_ml=state.cumulative_urine_ml + urine_ml,
    )
    return next_state, urine_ml


def death_hazard(state: HiddenState, patients: Patients) -> np.ndarray:
    """Probability of dying within the next hour."""
    log_hazard = (
        -10.6 + 0.42 * state.total_damage + 0.15 * np.maximum(state.lactate - 2.0, 0.0) + patients.frailty
    )
    return 1.0 - np.exp(-np.exp(log_hazard))  # (P14)


def discharge_hazard(state: HiddenState, mean_bp: np.ndarray, vaso_dose: np.ndarray, hour: int) -> np.ndarray:
    """Probability of leaving the ICU alive within the next hour: only stable patients, after 12 h."""
    stable = (state.total_damage < 6.0) & (mean_bp > 65.0) & (vaso_dose == 0.0) & ~state.mechvent
    return np.where(stable & (hour >= 12), 0.02, 0.0)


def post_stay_death_probability(state: HiddenState, patients: Patients) -> np.ndarray:
    """Death in hospital after the 72-hour window (or after ICU discharge), from the final state."""
    logit = -5.5 + 0.5 * state.total_damage + 0.2 * state.infection + patients.frailty  # (P15)
    return 1.0 / (1.0 + np.exp(-logit))


def later_death_probability(state: HiddenState, patients: Patients) -> np.ndarray:
    """Death after hospital discharge and within 90 days, from the final state and frailty."""
    logit = -5.0 + 0.25 * state.total_damage + 1.2 * patients.frailty  # (P16)
    return 1.0 / (1.0 + np.exp(-logit))


def observe(
    state: HiddenState,
    patients: Patients,
    vaso_dose: np.ndarray,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """The charted columns of an hour in raw MIMIC units, with noise, before missingness. Derived
    columns (Shock_Index, PaO2_FiO2, urine and balance totals) are the chart's to compute."""
    n = patients.n

    def noisy(mean: np.ndarray | float, sd: float) -> np.ndarray:
        return mean + rng.normal(0.0, sd, n)

    def lognoisy(median: np.ndarray | float, sigma: float) -> np.ndarray:
        return median * rng.lognormal(0.0, sigma, n)

    renal, hepatic, coagulation, respiratory, neurological, _ = state.lab_damage
    mean_bp = np.clip(noisy(mean_arterial_pressure(state, patients, vaso_dose), 4.0), 20, 160)
    pulse = np.clip(noisy(patients.pulse_pressure, 5.0), 15, 110)
    heart_rate = np.clip(
        noisy(78 + 45 * (1 - preload(state.volume)) + 18 * state.infection + 25 * vaso_dose, 7.0), 35, 190
    )
    fio2 = np.where(state.mechvent, 0.3 + 0.15 * respiratory, 0.21 + 0.07 * respiratory)
    fio2 = np.clip(np.round(noisy(fio2, 0.04) * 20) / 20, 0.21, 1.0)
    pf_ratio = np.clip(lognoisy(470 - 95 * respiratory, 0.12), 40, 600)
    pao2 = np.clip(pf_ratio * fio2, 30, 550)
    spo2 = np.clip(noisy(100 * pao2**2.7 / (pao2**2.7 + 26.8**2.7), 1.2), 60, 100)
    bicarbonate = np.clip(noisy(25 - 1.6 * (state.lactate - 1) - 1.5 * renal, 1.5), 5, 45)
    paco2 = np.clip(noisy(np.where(state.mechvent, 40.0, 1.5 * bicarbonate + 8 + 2), 4.0), 15, 90)
    ph = np.clip(7.61 + np.log10(bicarbonate / (0.03 * paco2)) - 1.47 + rng.normal(0, 0.02, n), 6.8, 7.7)
    dilution = state.cumulative_fluid_ml / 6000.0
    chloride = noisy(103 + 1.2 * state.cumulative_fluid_ml / 1000.0 - 0.3 * (bicarbonate - 24), 2.5)
    gcs = np.where(state.mechvent, noisy(8 - 1.2 * neurological, 2.5), noisy(15 - 2.6 * neurological, 1.2))
    creatinine = lognoisy(patients.baseline_creatinine * (1 + 0.9 * renal + 0.15 * renal**2), 0.08)
    prothrombin_time = np.clip(lognoisy(13 * (1 + 0.14 * coagulation), 0.06), 9, 80)
    return {
        "gender": patients.female.astype(np.float64),
        "age": patients.age,
        "elixhauser": patients.elixhauser.astype(np.float64),
        "re_admission": patients.re_admission.astype(np.float64),
        "Weight_kg": patients.weight_kg,
        "GCS": np.clip(np.round(gcs), 3, 15),
        "HR": heart_rate,
        "SysBP": mean_bp + 2 * pulse / 3,
        "MeanBP": mean_bp,
        "DiaBP": mean_bp - pulse / 3,
        "RR": np.clip(
            noisy(15 + 6 * state.infection + 2.5 * respiratory + 1.2 * (state.lactate - 1), 2.5), 6, 45
        ),
        "SpO2": spo2,
        "Temp_C": np.clip(noisy(36.9 + 1.1 * state.infection * (1 - 0.2 * patients.age / 64), 0.35), 33, 42),
        "FiO2_1": fio2,
        "Potassium": np.clip(noisy(4.0 + 0.35 * renal, 0.35), 2.5, 7.5),
        "Sodium": np.clip(noisy(139 + 0.6 * state.cumulative_fluid_ml / 1000.0, 2.8), 120, 160),
        "Chloride": np.clip(chloride, 85, 130),
        "Glucose": np.clip(lognoisy(125 + 25 * state.infection + 5 * patients.elixhauser, 0.22), 40, 600),
        "BUN": np.clip(lognoisy(17 * (patients.baseline_creatinine + 0.8 * renal) / 0.9, 0.15), 3, 180),
        "Creatinine": np.clip(creatinine, 0.2, 12),
        "Magnesium": np.clip(noisy(2.0 + 0.1 * renal, 0.25), 1.0, 4.0),
        "Calcium": np.clip(noisy(8.4 - 0.6 * dilution, 0.5), 5.5, 11.5),
        "Ionised_Ca": np.clip(noisy(1.13 - 0.05 * dilution - 0.02 * (state.lactate - 1), 0.06), 0.6, 1.6),
        "CO2_mEqL": np.clip(bicarbonate + rng.normal(1.0, 1.0, n), 5, 45),
        "SGOT": np.clip(lognoisy(32 * (1 + 2.2 * hepatic**1.5), 0.35), 5, 8000),
        "SGPT": np.clip(lognoisy(28 * (1 + 1.8 * hepatic**1.5), 0.35), 5, 8000),
        "Total_bili": np.clip(lognoisy(0.6 * (1 + 1.3 * hepatic**1.6), 0.2), 0.1, 40),
        "Albumin": np.clip(noisy(3.0 - 0.25 * state.infection - 0.4 * dilution, 0.35), 1.0, 5.0),
        "Hb": np.clip(noisy(patients.baseline_haemoglobin - 1.8 * dilution, 0.5), 4, 18),
        "WBC_count": np.clip(lognoisy(8 + 9 * state.infection, 0.25), 0.2, 80),
        "Platelets_count": np.clip(
            lognoisy(240 * np.exp(-0.5 * coagulation) * (1 - 0.1 * dilution), 0.15), 5, 900
        ),
        "PTT": np.clip(lognoisy(31 * (1 + 0.18 * coagulation), 0.1), 18, 150),
        "PT": prothrombin_time,
        "INR": prothrombin_time / 12.0,  # one measurement, reported both ways
        "Arterial_pH": ph,
        "paO2": pao2,
        "paCO2": paco2,
        "Arterial_BE": bicarbonate - 24.2 + 14.8 * (ph - 7.4),
        "HCO3": bicarbonate,
        "Arterial_lactate": np.clip(lognoisy(state.lactate, 0.06), 0.3, 30),
        "mechvent": state.mechvent.astype(np.float64),
    }
