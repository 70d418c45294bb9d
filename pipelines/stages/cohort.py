"""Stages `cohort` (write the synthetic cohort) and `simulate` (a policy's true outcome on it).

`run_cohort` writes the physician-treated cohort to one file, CSV or parquet by suffix, in the
`hourly` format or as the AI Clinician `mimictable` (4-hour blocs built with aggregate_to_steps).
`run_simulate` rolls a reference policy or a trained policy folder out in closed loop and returns
the JSON-ready summary (mortality with its 95% interval, mean discounted return).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import pydantic

from pipelines.run.artifacts import RunFolder, record_stage, write_table
from pipelines.run.progress import progress_bar
from sepsis_rl.cohort.schema import (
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
from sepsis_rl.cohort.simulator import REFERENCE_POLICIES, generate_cohort, rollout
from sepsis_rl.config import StrictConfig
from sepsis_rl.errors import UserInputError
from sepsis_rl.features.aggregation import aggregate_to_steps

MAX_PATIENTS = 1_000_000  # about 60 GB of hourly rows; beyond that no machine here holds the table


class CohortConfig(StrictConfig):
    patients: int = pydantic.Field(5000, gt=0, le=MAX_PATIENTS, description="Stays to generate")
    seed: int = pydantic.Field(0, ge=0, description="Same seed, byte-identical cohort")
    out: Path = pydantic.Field(Path("cohort.parquet"), description="Output file, .csv or .parquet")
    format: Literal["hourly", "mimictable"] = pydantic.Field(
        "hourly", description="One row per hour, or per 4-hour bloc"
    )


class SimulateConfig(StrictConfig):
    policy: str = pydantic.Field(
        "physician", description="physician, no-treatment, random, oracle, or a trained policy folder"
    )
    patients: int = pydantic.Field(5000, gt=0, le=MAX_PATIENTS, description="New simulated patients")
    seed: int = pydantic.Field(
        0, ge=0, description="Which new patients (the same seed gives every policy the same ones)"
    )
    gamma: float = pydantic.Field(
        0.99, gt=0, le=1, description="Discount of the terminal +-15 in mean_return"
    )
    device: str = pydantic.Field("cpu", description="Where a trained policy's network runs")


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


def run_simulate(config: SimulateConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    policy, transform, inputs = _resolve_policy(config, run)
    with progress_bar(f"rollout {config.policy}", total=18, quiet=quiet) as progress:
        result = rollout(
            policy, config.patients, config.seed, transform=transform, gamma=config.gamma, progress=progress
        )
    record_stage(run, "simulate", config, config.seed, inputs=inputs, outputs=[])
    return {**result.to_dict(), "policy": config.policy, "seed": config.seed}


def _resolve_policy(config: SimulateConfig, run: RunFolder):
    """A reference name as it is, or a policy folder loaded with the run's fitted transform."""
    if config.policy in REFERENCE_POLICIES:
        return config.policy, None, []
    folder = Path(config.policy)
    if not folder.is_dir():
        raise UserInputError(
            f"--policy {config.policy}: neither a reference policy ({', '.join(REFERENCE_POLICIES)}) "
            "nor a policy folder"
        )
    from sepsis_rl.features.transform import CohortTransform
    from sepsis_rl.policy import load_policy
    from sepsis_rl.runtime import resolve_device

    policy = load_policy(folder, device=str(resolve_device(config.device)))
    transform_path = run.require(run.transform, "preprocess")
    try:
        payload = json.loads(transform_path.read_text())
    except json.JSONDecodeError as error:
        raise UserInputError(f"{transform_path}: not valid JSON ({error})") from None
    return policy, CohortTransform.from_dict(payload), [transform_path, folder / "weights.pt"]
