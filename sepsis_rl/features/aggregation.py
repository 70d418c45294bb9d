"""Hourly rows -> raw 4-hour steps, vectorised (groupby reductions, no per-row Python).

Step k of a stay covers hours [4k, 4k + 4) from the stay's first charttime; only the first 72 hours
count (at most 18 steps). State features are the mean over the step (the paper, D.2: "s is the
average of the physiological indicators over the 4-hour period"), IV fluid is the step's sum and the
vasopressor the step's maximum ("a is the maximum dose"). Empty steps inside a stay get a row with
the last value carried forward and no drug. Nothing is imputed or normalised here.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from sepsis_rl.data.schema import (
    BLOC_COLUMN,
    FEATURE_COLUMNS,
    HOURS_PER_STEP,
    IV_FLUID_COLUMN,
    MAX_STEPS,
    OUTCOME_COLUMNS,
    STAY_COLUMN,
    STEP_COLUMN,
    TIME_COLUMN,
    URINE_COLUMN,
    VASO_DOSE_COLUMN,
)
from sepsis_rl.features.transform import clip_to_bounds


def step_index(hourly: pd.DataFrame) -> np.ndarray:
    """The 4-hour step of each hourly row: floor(hours since the stay's first charttime / 4)."""
    times = hourly[TIME_COLUMN]
    first = times.groupby(hourly[STAY_COLUMN], sort=False).transform("min")
    hours = (times - first).to_numpy() / np.timedelta64(1, "h")
    return np.floor(hours / HOURS_PER_STEP).astype(np.int64)


def aggregate_to_steps(hourly: pd.DataFrame) -> pd.DataFrame:
    """Raw 4-hour steps of the `hourly` format, one row per stay and step, sorted by (stay, step).

    Hourly values are clipped to the physiological bounds before averaging, so that one charting
    error cannot move a mean. Missing hourly doses count as no drug; `urine_output` stays NaN in a
    step where none was charted. Outcome columns present in the input are kept (first value of the
    stay)."""
    hourly, steps = _first_steps(hourly)
    outcomes = [column for column in OUTCOME_COLUMNS if column in hourly.columns]
    stay_outcomes = hourly.groupby(STAY_COLUMN, sort=True)[outcomes].first() if outcomes else None
    return complete_steps(_step_aggregates(hourly, steps), stay_outcomes)


def charted_steps(hourly: pd.DataFrame) -> pd.DataFrame:
    """`aggregate_to_steps` without its gap rows and outcomes: only the steps in which a stay has
    hourly rows, sorted by (stay, step)."""
    return _step_aggregates(*_first_steps(hourly))


def _first_steps(hourly: pd.DataFrame) -> tuple[pd.DataFrame, np.ndarray]:
    """The rows of the first MAX_STEPS steps and their step."""
    steps = step_index(hourly)
    within = steps < MAX_STEPS
    return hourly.loc[within], steps[within]


def _step_aggregates(hourly: pd.DataFrame, steps: np.ndarray) -> pd.DataFrame:
    keys = [hourly[STAY_COLUMN].to_numpy(), steps]
    features = clip_to_bounds(hourly[list(FEATURE_COLUMNS)])
    aggregated = features.groupby(keys, sort=True).mean()
    aggregated[IV_FLUID_COLUMN] = hourly["input_hourly"].groupby(keys, sort=True).sum(min_count=0).to_numpy()
    aggregated[VASO_DOSE_COLUMN] = (
        hourly["max_dose_vaso"].groupby(keys, sort=True).max().fillna(0.0).to_numpy()
    )
    aggregated[URINE_COLUMN] = hourly["output_hourly"].groupby(keys, sort=True).sum(min_count=1).to_numpy()
    aggregated.index.names = [STAY_COLUMN, STEP_COLUMN]
    return aggregated.reset_index()


def step_start_times(cohort: pd.DataFrame, steps: pd.DataFrame, epoch_seconds: bool) -> pd.Series:
    """When each step of `steps` (stay, step) begins: its stay's first charttime in `cohort` plus 4 h
    per step, indexed like `steps`. `epoch_seconds`: the `mimictable` format's charttime (seconds
    since 1970, read as UTC)."""
    first = cohort.groupby(STAY_COLUMN)[TIME_COLUMN].min()
    if epoch_seconds:
        first = pd.to_datetime(first, unit="s", utc=True)
    starts = first.reindex(steps[STAY_COLUMN].to_numpy()).set_axis(steps.index)
    return starts + pd.to_timedelta(steps[STEP_COLUMN] * HOURS_PER_STEP, unit="h")


def bloc_index(table: pd.DataFrame) -> np.ndarray:
    """The 4-hour step of each `mimictable` row: bloc - the stay's first bloc."""
    first = table.groupby(STAY_COLUMN, sort=False)[BLOC_COLUMN].transform("min")
    return (table[BLOC_COLUMN] - first).to_numpy().astype(np.int64)


def blocs_to_steps(table: pd.DataFrame) -> pd.DataFrame:
    """Raw 4-hour steps of the `mimictable` format (first 18 blocs of each stay)."""
    steps = bloc_index(table)
    within = steps < MAX_STEPS
    table = table.loc[within]
    frame = clip_to_bounds(table[list(FEATURE_COLUMNS)]).reset_index(drop=True)
    frame.insert(0, STAY_COLUMN, table[STAY_COLUMN].to_numpy())
    frame.insert(1, STEP_COLUMN, steps[within])
    frame[IV_FLUID_COLUMN] = table["input_4hourly"].fillna(0.0).to_numpy()
    frame[VASO_DOSE_COLUMN] = table["max_dose_vaso"].fillna(0.0).to_numpy()
    frame[URINE_COLUMN] = table["output_4hourly"].to_numpy()
    outcomes = [column for column in OUTCOME_COLUMNS if column in table.columns]
    stay_outcomes = table.groupby(STAY_COLUMN, sort=True)[outcomes].first() if outcomes else None
    return complete_steps(frame.sort_values([STAY_COLUMN, STEP_COLUMN], kind="stable"), stay_outcomes)


def complete_steps(steps: pd.DataFrame, stay_outcomes: pd.DataFrame | None) -> pd.DataFrame:
    """Every step 0..last of each stay: gaps get a row with no drug and the features carried
    forward from the stay's previous step (never across stays)."""
    last = steps.groupby(STAY_COLUMN, sort=True)[STEP_COLUMN].max()
    stay_ids = np.repeat(last.index.to_numpy(), last.to_numpy() + 1)
    offsets = np.repeat(np.cumsum(last.to_numpy() + 1) - (last.to_numpy() + 1), last.to_numpy() + 1)
    grid = pd.MultiIndex.from_arrays(
        [stay_ids, np.arange(len(stay_ids)) - offsets], names=[STAY_COLUMN, STEP_COLUMN]
    )
    full = steps.set_index([STAY_COLUMN, STEP_COLUMN]).reindex(grid)
    feature_columns = list(FEATURE_COLUMNS)
    full[feature_columns] = full[feature_columns].groupby(level=STAY_COLUMN, sort=False).ffill()
    full[[IV_FLUID_COLUMN, VASO_DOSE_COLUMN]] = full[[IV_FLUID_COLUMN, VASO_DOSE_COLUMN]].fillna(0.0)
    full = full.reset_index()
    if stay_outcomes is not None:
        outcomes = stay_outcomes.reindex(full[STAY_COLUMN].to_numpy())
        for column in stay_outcomes.columns:
            full[column] = outcomes[column].to_numpy()
    return full
