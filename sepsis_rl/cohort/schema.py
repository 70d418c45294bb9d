"""The MIMIC-style input formats, built on the column names of the AI Clinician table that
`sepsis_rl.data.schema` holds (features and cohort both read them).

Two input formats share the feature columns: `hourly` (one row per stay and chart hour, doses of
the hour) and `mimictable` (the AI Clinician table, already in 4-hour blocs).
"""

from __future__ import annotations

from sepsis_rl.data.schema import BLOC_COLUMN, FEATURE_COLUMNS, STAY_COLUMN, TIME_COLUMN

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
