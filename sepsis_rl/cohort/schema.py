"""The MIMIC-style input schema: column names of the AI Clinician table (see ../shared/design.md).

Two input formats share the feature columns: `hourly` (one row per stay and chart hour, doses of
the hour) and `mimictable` (the AI Clinician table, already in 4-hour blocs).
"""

from __future__ import annotations

STAY_COLUMN = "icustayid"
TIME_COLUMN = "charttime"
BLOC_COLUMN = "bloc"

# Every state feature, in the order of the state vector (`s_<feature>` columns).
FEATURE_COLUMNS = (
    "gender",
    "age",
    "elixhauser",
    "re_admission",
    "Weight_kg",
    "GCS",
    "HR",
    "SysBP",
    "MeanBP",
    "DiaBP",
    "RR",
    "SpO2",
    "Temp_C",
    "FiO2_1",
    "Potassium",
    "Sodium",
    "Chloride",
    "Glucose",
    "BUN",
    "Creatinine",
    "Magnesium",
    "Calcium",
    "Ionised_Ca",
    "CO2_mEqL",
    "SGOT",
    "SGPT",
    "Total_bili",
    "Albumin",
    "Hb",
    "WBC_count",
    "Platelets_count",
    "PTT",
    "PT",
    "INR",
    "Arterial_pH",
    "paO2",
    "paCO2",
    "Arterial_BE",
    "HCO3",
    "Arterial_lactate",
    "mechvent",
    "Shock_Index",
    "PaO2_FiO2",
    "output_total",
    "cumulated_balance",
)
OUTCOME_COLUMNS = ("died_in_hosp", "mortality_90d")

# hourly: IV fluid given in the hour (mL), the hour's maximum vasopressor dose (mcg/kg/min
# norepinephrine-equivalent), urine output of the hour (mL).
HOURLY_DOSE_COLUMNS = ("input_hourly", "max_dose_vaso", "output_hourly")
HOURLY_COLUMNS = (STAY_COLUMN, TIME_COLUMN, *FEATURE_COLUMNS, *HOURLY_DOSE_COLUMNS)

# mimictable: the same per 4-hour bloc (`median_dose_vaso` is read when present, not needed).
MIMICTABLE_DOSE_COLUMNS = ("input_4hourly", "max_dose_vaso", "output_4hourly")
MIMICTABLE_OPTIONAL_COLUMNS = ("median_dose_vaso",)
MIMICTABLE_COLUMNS = (BLOC_COLUMN, STAY_COLUMN, TIME_COLUMN, *FEATURE_COLUMNS, *MIMICTABLE_DOSE_COLUMNS)

# The largest dose or output a row can hold: (high, unit). Far above any treatment (an infusion
# pump delivers at most a few litres an hour; 100 mcg/kg/min is some 30 times the largest
# norepinephrine doses given), so a value above it is a unit or export error, not a patient.
ML_PER_HOUR_MAX = 20_000
DOSE_BOUNDS: dict[str, tuple[float, str]] = {
    "input_hourly": (ML_PER_HOUR_MAX, "mL in the hour"),
    "output_hourly": (ML_PER_HOUR_MAX, "mL in the hour"),
    "input_4hourly": (4 * ML_PER_HOUR_MAX, "mL in the 4-hour bloc"),
    "output_4hourly": (4 * ML_PER_HOUR_MAX, "mL in the 4-hour bloc"),
    "max_dose_vaso": (100, "mcg/kg/min norepinephrine-equivalent"),
}

# Columns of the raw 4-hour steps that `aggregate_to_steps` returns besides the features.
STEP_COLUMN = "step"
IV_FLUID_COLUMN = "iv_fluid"  # mL of IV fluid in the 4-hour step (sum)
VASO_DOSE_COLUMN = "vaso_dose"  # maximum vasopressor dose in the step, mcg/kg/min
URINE_COLUMN = "urine_output"  # mL of urine in the step (sum); NaN when none was charted

HOURS_PER_STEP = 4
MAX_HOURS = 72
MAX_STEPS = MAX_HOURS // HOURS_PER_STEP
