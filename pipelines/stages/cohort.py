"""Stage `cohort`: write the synthetic cohort.

`run_cohort` writes the physician-treated cohort to one file, CSV or parquet by suffix, in the
`hourly` format or as the AI Clinician `mimictable` (4-hour blocs built with aggregate_to_steps).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from pipelines.run.artifacts import RunFolder, record_stage, write_table
from pipelines.run.progress import progress_bar
from pipelines.stages.config import CohortConfig
from sepsis_rl.cohort.simulator import generate_cohort
from sepsis_rl.data.schema import (
    BLOC_COLUMN,
    FEATURE_COLUMNS,
    HOURS_PER_STEP,
    IV_FLUID_COLUMN,
    OUTCOME_COLUMNS,
    STAY_COLUMN,
    STEP_COLUMN,
    TIME_COLUMN,
    URINE_COLUMN,
    VASO_DOSE_COLUMN,
)
from sepsis_rl.errors import UserInputError
from sepsis_rl.features.aggregation import aggregate_to_steps


def run_cohort(config: CohortConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    if config.out.suffix.lower() not in {".csv", ".parquet"}:
        raise UserInputError(
            f"--out {config.out}: unknown suffix {config.out.suffix!r} (use .csv or .parquet)"
        )
    with progress_bar("synthetic cohort", total=18, quiet=quiet) as progress:
        hourly = generate_cohort(config.patients, config.seed, progress=progress)
    table = hourly if config.format == "hourly" else to_mimictable(hourly)
    write_table(config.out, table)
    record_stage(run, "cohort", config, config.seed, inputs=[], outputs=[config.out])
    stays = hourly.groupby(STAY_COLUMN, sort=False)
    return {
        "out": str(config.out),
        "format": config.format,
        "stays": config.patients,
        "rows": len(table),
        "mortality": round(float(stays["died_in_hosp"].first().mean()), 4),
        "mortality_90d": round(float(stays["mortality_90d"].first().mean()), 4),
        "mean_hours": round(float(stays.size().mean()), 2),
    }


def to_mimictable(hourly: pd.DataFrame) -> pd.DataFrame:
    """The AI Clinician table: one row per stay and 4-hour bloc (bloc 1 = the first 4 hours),
    `charttime` the bloc's start in epoch seconds, features the bloc means (carried forward where
    a bloc has none), `input_4hourly` summed, `max_dose_vaso` the bloc maximum."""
    steps = aggregate_to_steps(hourly)
    admission = hourly.groupby(STAY_COLUMN, sort=True)[TIME_COLUMN].min()
    start = admission.reindex(steps[STAY_COLUMN].to_numpy()).to_numpy() + (
        steps[STEP_COLUMN].to_numpy() * HOURS_PER_STEP * np.timedelta64(1, "h")
    )
    table = {
        BLOC_COLUMN: steps[STEP_COLUMN].to_numpy() + 1,
        STAY_COLUMN: steps[STAY_COLUMN].to_numpy(),
        TIME_COLUMN: start.astype("datetime64[s]").astype(np.int64),
    }
    # means of float32 charted values: rounded so that the file shows 67.7, not 67.69999694824219
    rounded = lambda column: np.round(steps[column].to_numpy(np.float64), 4)
    table.update({column: rounded(column) for column in FEATURE_COLUMNS})
    table.update(
        input_4hourly=rounded(IV_FLUID_COLUMN),
        max_dose_vaso=rounded(VASO_DOSE_COLUMN),
        output_4hourly=rounded(URINE_COLUMN),
    )
    table.update({column: steps[column].to_numpy() for column in OUTCOME_COLUMNS})
    return pd.DataFrame(table)
