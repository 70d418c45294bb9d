"""Hand-made MIMIC-style tables for the features, cohort and preprocess tests: every feature at a
typical healthy adult value (SOFA 0) unless a test says otherwise."""

from __future__ import annotations

import numpy as np
import pandas as pd

from sepsis_rl.data.schema import FEATURE_COLUMNS

TYPICAL = {
    "gender": 1,
    "age": 65,
    "elixhauser": 3,
    "re_admission": 0,
    "Weight_kg": 80,
    "GCS": 15,
    "HR": 80,
    "SysBP": 120,
    "MeanBP": 85,
    "DiaBP": 70,
    "RR": 16,
    "SpO2": 97,
    "Temp_C": 37,
    "FiO2_1": 0.21,
    "Potassium": 4,
    "Sodium": 140,
    "Chloride": 100,
    "Glucose": 110,
    "BUN": 15,
    "Creatinine": 1.0,
    "Magnesium": 2,
    "Calcium": 9,
    "Ionised_Ca": 1.2,
    "CO2_mEqL": 24,
    "SGOT": 30,
    "SGPT": 30,
    "Total_bili": 0.8,
    "Albumin": 4,
    "Hb": 13,
    "WBC_count": 8,
    "Platelets_count": 250,
    "PTT": 30,
    "PT": 12,
    "INR": 1.0,
    "Arterial_pH": 7.4,
    "paO2": 95,
    "paCO2": 40,
    "Arterial_BE": 0,
    "HCO3": 24,
    "Arterial_lactate": 1.0,
    "mechvent": 0,
    "Shock_Index": 0.67,
    "PaO2_FiO2": 452,
    "output_total": 1000,
    "cumulated_balance": 500,
}
assert set(TYPICAL) == set(FEATURE_COLUMNS)


def hourly_stay(stay: int, hours: list[int] | int, died: float = 0, **columns) -> pd.DataFrame:
    """Rows of one stay at the given hours since 2130-01-01 00:00 (or hours 0..n-1). Keyword
    columns override the typical values with one value or one per row."""
    hours = list(range(hours)) if isinstance(hours, int) else hours
    frame = pd.DataFrame(
        {"icustayid": stay, "charttime": pd.Timestamp("2130-01-01") + pd.to_timedelta(hours, "h")}
    )
    for column, value in {
        **TYPICAL,
        "input_hourly": 0.0,
        "max_dose_vaso": 0.0,
        "output_hourly": 100.0,
        "died_in_hosp": died,
        "mortality_90d": died,
        **columns,
    }.items():
        frame[column] = np.asarray(value, dtype=np.float64) if np.ndim(value) else float(value)
    return frame


def hourly_cohort(n_stays: int, hours: int = 24, seed: int = 0) -> pd.DataFrame:
    """A random but valid hourly cohort: a third of the stays die, doses vary, labs are sparse."""
    rng = np.random.default_rng(seed)
    stays = []
    for stay in range(1, n_stays + 1):
        length = int(rng.integers(hours // 2, hours + 1))
        died = float(stay % 3 == 0)
        noise = {
            column: TYPICAL[column] * (1 + 0.1 * rng.standard_normal(length))
            for column in ("HR", "MeanBP", "Creatinine")
        }
        lactate = np.where(rng.random(length) < 0.3, 1 + died * 2 + rng.random(length), np.nan)
        stays.append(
            hourly_stay(
                stay,
                length,
                died=died,
                Arterial_lactate=lactate,
                input_hourly=np.where(rng.random(length) < 0.5, rng.uniform(10, 200, length), 0.0),
                max_dose_vaso=np.where(rng.random(length) < 0.3, rng.uniform(0.01, 0.5, length), 0.0),
                **noise,
            )
        )
    return pd.concat(stays, ignore_index=True)
