"""Readers of the two input formats, with every validation a user's file needs.

Each reader returns a typed frame or raises one UserInputError that names the file, the column and
the first bad row. Rows are numbered from 1 = the first data row (line 2 of a CSV file).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pandas as pd

from sepsis_rl.cohort.presets import column_preset
from sepsis_rl.cohort.schema import (
    DOSE_BOUNDS,
    HOURLY_COLUMNS,
    HOURLY_DOSE_COLUMNS,
    MIMICTABLE_COLUMNS,
    MIMICTABLE_DOSE_COLUMNS,
    MIMICTABLE_OPTIONAL_COLUMNS,
)
from sepsis_rl.config import read_toml
from sepsis_rl.data.schema import BLOC_COLUMN, FEATURE_COLUMNS, OUTCOME_COLUMNS, STAY_COLUMN, TIME_COLUMN
from sepsis_rl.errors import ParameterError, UserInputError
from sepsis_rl.features.transform import CLIP_BOUNDS

FORMATS = ("hourly", "mimictable")
EXPECTED_TIME_FORMAT = "YYYY-MM-DD HH:MM[:SS], optionally with a UTC offset like -05:00, or epoch seconds"
LATEST_YEAR = 2300  # MIMIC shifts its dates into 2100-2200


def read_table(path: Path | str) -> pd.DataFrame:
    """A CSV or parquet file (by suffix) as a frame with at least one data row."""
    path = Path(path)
    if path.is_dir():
        raise ParameterError("input", f"{path}: is a directory, not a file")
    if not path.is_file():
        raise ParameterError("input", f"{path}: not found")
    suffix = path.suffix.lower()
    if suffix not in {".csv", ".parquet"}:
        raise ParameterError("input", f"{path}: unknown suffix {suffix!r} (use .csv or .parquet)")
    try:
        frame = pd.read_csv(path, low_memory=False) if suffix == ".csv" else pd.read_parquet(path)
    except pd.errors.EmptyDataError:
        raise UserInputError(f"{path}: empty file") from None
    except (pd.errors.ParserError, UnicodeDecodeError, OSError, ValueError) as error:
        raise UserInputError(
            f"{path}: not a readable {suffix[1:]} file ({str(error).splitlines()[0]})"
        ) from None
    if frame.empty:
        raise UserInputError(f"{path}: empty file (no data rows)")
    if suffix == ".csv":
        _check_csv_fields(path)
    return frame


def _check_csv_fields(path: Path) -> None:
    """Every row holds the header's number of fields and no column is named twice: pandas pads a
    short row (a file cut in its last row) with NaN and renames a second `HR` to `HR.1`, without a
    word. Counted on the bytes (fast) when no field is quoted; else row by row."""
    with open(path, newline="", encoding="utf-8-sig", errors="replace") as handle:
        header = next(csv.reader(handle))
    repeated = next((name for name in header if header.count(name) > 1), None)
    if repeated is not None:
        raise UserInputError(f"{path}: column {repeated!r} is named twice in the header")
    data = np.fromfile(path, dtype=np.uint8)
    if not (data == ord('"')).any():
        lines = np.count_nonzero(data == ord("\n")) + int(data[-1] != ord("\n"))
        # pandas refuses a row with too many fields, so no row has more: equal totals, equal rows
        if np.count_nonzero(data == ord(",")) == lines * (len(header) - 1):
            return
    with open(path, newline="", encoding="utf-8-sig", errors="replace") as handle:
        rows = (row for row in csv.reader(handle) if row)  # pandas skips blank lines
        next(rows)
        for number, row in enumerate(rows, start=1):
            if len(row) != len(header):
                after = f"after column {header[len(row) - 1]!r}" if len(row) < len(header) else "too long"
                raise UserInputError(
                    f"{path}: row {number}: {len(row)} fields where the header has {len(header)} "
                    f"(the row ends {after}: cut short or shifted)"
                )


def read_column_map(path: Path | str, known_columns: tuple[str, ...]) -> dict[str, str]:
    """A TOML file of `design_name = "user column"` pairs, as {user column: design name}."""
    mapping = read_toml(path, what="column map")
    renames = {}
    for design_name, user_column in mapping.items():
        if design_name not in known_columns:
            raise ParameterError(
                "columns", f"{path}: unknown key {design_name!r} (not a column of the format)"
            )
        if not isinstance(user_column, str):
            raise ParameterError(
                "columns", f"{path}: key {design_name!r} must map to a column name (a string)"
            )
        renames[user_column] = design_name
    return renames


def apply_column_map(
    frame: pd.DataFrame, renames: dict[str, str], source: Path, map_path: Path
) -> pd.DataFrame:
    for user_column, design_name in renames.items():
        if user_column not in frame.columns:
            raise ParameterError(
                "columns", f"{map_path}: column {user_column!r} (for {design_name}) not in {source}"
            )
        if design_name in frame.columns and design_name != user_column:
            raise ParameterError(
                "columns",
                f"{map_path}: {source} already has a column {design_name!r}; "
                f"mapping {user_column!r} onto it would duplicate it",
            )
    return frame.rename(columns=renames)


def read_hourly(path: Path | str, column_map: Path | str | None = None) -> pd.DataFrame:
    """The `hourly` format, validated: numeric features, datetime `charttime`, one row per
    (stay, hour) in increasing time within each stay, non-negative doses. Missing doses stay NaN
    (the aggregation counts them as no drug given)."""
    path = Path(path)
    frame = _read_renamed(path, column_map, (*HOURLY_COLUMNS, *OUTCOME_COLUMNS))
    _require_columns(frame, HOURLY_COLUMNS, path)
    frame[TIME_COLUMN] = _timestamps(frame[TIME_COLUMN], path)
    _check_common(frame, (*FEATURE_COLUMNS, *HOURLY_DOSE_COLUMNS), HOURLY_DOSE_COLUMNS, TIME_COLUMN, path)
    return frame


def read_mimictable(path: Path | str, column_map: Path | str | None = None) -> pd.DataFrame:
    """The `mimictable` format (AI Clinician, 4-hour blocs, `charttime` in epoch seconds), validated
    like `read_hourly` with `bloc` as the time key."""
    path = Path(path)
    frame = _read_renamed(
        path, column_map, (*MIMICTABLE_COLUMNS, *MIMICTABLE_OPTIONAL_COLUMNS, *OUTCOME_COLUMNS)
    )
    _require_columns(frame, MIMICTABLE_COLUMNS, path)
    numeric = (
        BLOC_COLUMN,
        TIME_COLUMN,
        *FEATURE_COLUMNS,
        *MIMICTABLE_DOSE_COLUMNS,
        *[column for column in MIMICTABLE_OPTIONAL_COLUMNS if column in frame.columns],
    )
    _check_common(frame, numeric, MIMICTABLE_DOSE_COLUMNS, BLOC_COLUMN, path)
    _check_no_missing(frame, BLOC_COLUMN, path)
    return frame


def read_cohort(path: Path | str, input_format: str, column_map: Path | str | None = None) -> pd.DataFrame:
    preset = column_preset(column_map)
    if preset is not None:
        preset.check_format(input_format)
    if input_format == "hourly":
        return read_hourly(path, column_map)
    if input_format == "mimictable":
        return read_mimictable(path, column_map)
    raise ParameterError("format", f"unknown format {input_format!r} (use {' or '.join(FORMATS)})")


def require_outcome(frame: pd.DataFrame, outcome: str, path: Path | str) -> None:
    """The outcome column exists and holds 0, 1 or missing (a stay without outcome is dropped and counted)."""
    if outcome not in frame.columns:
        raise UserInputError(f"{path}: missing outcome column {outcome!r} (chosen by --outcome)")
    values = _numeric(frame, outcome, path)
    bad = values.notna() & ~values.isin([0, 1])
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0])
        raise UserInputError(
            f"{path}: column {outcome!r} row {row + 1}: {_shown(frame[outcome].iloc[row])} is not 0 or 1"
        )
    frame[outcome] = values


def _read_renamed(path: Path, column_map: Path | str | None, known_columns: tuple[str, ...]) -> pd.DataFrame:
    frame = read_table(path)
    preset = column_preset(column_map)
    if preset is not None:
        frame = apply_column_map(frame, preset.renames_in(frame), path, preset.name)
        return preset.convert_units(frame, path)
    if column_map is not None:
        frame = apply_column_map(frame, read_column_map(column_map, known_columns), path, Path(column_map))
    return frame


def _require_columns(frame: pd.DataFrame, required: tuple[str, ...], path: Path) -> None:
    missing = [column for column in required if column not in frame.columns]
    if missing:
        more = f" (and {len(missing) - 1} more: {', '.join(missing[1:4])}...)" if len(missing) > 1 else ""
        raise UserInputError(f"{path}: missing required column {missing[0]!r}{more}")


def _check_common(
    frame: pd.DataFrame, numeric: tuple[str, ...], doses: tuple[str, ...], time_key: str, path: Path
) -> None:
    """Numeric columns, integer stay ids, no duplicated or backwards time keys, doses in range."""
    for column in numeric:
        frame[column] = _numeric(frame, column, path)
    frame[STAY_COLUMN] = _numeric(frame, STAY_COLUMN, path)
    _check_no_missing(frame, STAY_COLUMN, path)
    ids = frame[STAY_COLUMN].to_numpy()
    not_integer = (ids != np.round(ids)) | (np.abs(ids) >= 2**53)  # beyond 2**53 a float is no exact id
    if not_integer.any():
        row = int(np.flatnonzero(not_integer)[0])
        raise UserInputError(
            f"{path}: column {STAY_COLUMN!r} row {row + 1}: {ids[row]:g} is not an integer id"
        )
    frame[STAY_COLUMN] = frame[STAY_COLUMN].astype(np.int64)
    _check_time_order(frame, time_key, path)
    _check_units(frame, path)
    for column in doses:
        negative = frame[column].to_numpy() < 0
        if negative.any():
            row = int(np.flatnonzero(negative)[0])
            raise UserInputError(
                f"{path}: column {column!r} row {row + 1}: negative dose {frame[column].iloc[row]:g}"
            )
        high, unit = DOSE_BOUNDS[column]
        too_large = frame[column].to_numpy() > high
        if too_large.any():
            row = int(np.flatnonzero(too_large)[0])
            raise UserInputError(
                f"{path}: column {column!r} row {row + 1}: {frame[column].iloc[row]:g} is out of range "
                f"(plausible: 0..{high:g} {unit}); check its unit"
            )


def _check_units(frame: pd.DataFrame, path: Path, sample_rows: int = 100_000) -> None:
    """A feature whose median lies outside its physiological range is in another unit (age in
    days, FiO2 in %, temperature in F): an error, not a column clipped to its bound. The median is
    taken on every k-th row, at most `sample_rows`, to stay fast."""
    sample = frame[list(FEATURE_COLUMNS)].iloc[:: max(1, len(frame) // sample_rows)]
    medians = sample.median()
    for column in FEATURE_COLUMNS:
        low, high, unit = CLIP_BOUNDS[column]
        if medians[column] < low or medians[column] > high:  # NaN (never charted) passes
            raise UserInputError(
                f"{path}: column {column!r}: median {medians[column]:g} is outside {low:g}..{high:g} {unit}; "
                f"convert it to {unit}"
            )


def _numeric(frame: pd.DataFrame, column: str, path: Path) -> pd.Series:
    """The column as float64; the first value that is not a finite number is an error."""
    values = frame[column]
    if pd.api.types.is_bool_dtype(values) or pd.api.types.is_numeric_dtype(values):
        numbers = values.astype(np.float64)
        bad = np.isinf(numbers.to_numpy())
    else:
        numbers = pd.to_numeric(values, errors="coerce").astype(np.float64)
        bad = (numbers.isna() & values.notna()).to_numpy() | np.isinf(numbers.to_numpy())
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise UserInputError(
            f"{path}: column {column!r} row {row + 1}: non-numeric value {_shown(values.iloc[row])}"
        )
    return numbers


def _timestamps(values: pd.Series, path: Path) -> pd.Series:
    """Naive UTC datetimes from ISO 8601 text (a UTC offset may change within a file, as it does
    at a daylight-saving change) or epoch seconds. Other text is refused rather than guessed:
    `01/02/2154` is 1 February or 2 January depending on the guess."""
    if pd.api.types.is_datetime64_any_dtype(values):
        times = values
    elif pd.api.types.is_numeric_dtype(values):
        times = pd.to_datetime(values, unit="s", errors="coerce")
    else:
        times = pd.to_datetime(values, errors="coerce", format="ISO8601", utc=True)
    bad = (times.isna() & values.notna()).to_numpy()
    if pd.api.types.is_numeric_dtype(values):  # epoch milliseconds or nanoseconds land past 2300
        bad = bad | (times.dt.year > LATEST_YEAR).to_numpy()
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise UserInputError(
            f"{path}: column {TIME_COLUMN!r} row {row + 1}: {_shown(values.iloc[row])} is not a timestamp "
            f"in the expected format ({EXPECTED_TIME_FORMAT})"
        )
    if times.isna().any():
        row = int(np.flatnonzero(times.isna().to_numpy())[0])
        raise UserInputError(f"{path}: column {TIME_COLUMN!r} row {row + 1}: missing value")
    if getattr(times.dt, "tz", None) is not None:
        times = times.dt.tz_convert(None)
    return times


def _check_no_missing(frame: pd.DataFrame, column: str, path: Path) -> None:
    missing = frame[column].isna().to_numpy()
    if missing.any():
        raise UserInputError(
            f"{path}: column {column!r} row {int(np.flatnonzero(missing)[0]) + 1}: missing value"
        )


def _check_time_order(frame: pd.DataFrame, time_key: str, path: Path) -> None:
    """Within each stay the time key strictly increases in file order (stays may interleave)."""
    order = np.argsort(frame[STAY_COLUMN].to_numpy(), kind="stable")
    ids = frame[STAY_COLUMN].to_numpy()[order]
    times = frame[time_key].to_numpy()[order]
    same_stay = ids[1:] == ids[:-1]
    for problem, bad in (
        ("duplicated (stay, time)", same_stay & (times[1:] == times[:-1])),
        ("out of order (earlier than the stay's previous row)", same_stay & (times[1:] < times[:-1])),
    ):
        if bad.any():
            row = int(order[1:][bad].min())
            raise UserInputError(
                f"{path}: column {time_key!r} row {row + 1}: {problem}, stay {int(frame[STAY_COLUMN].iloc[row])} "
                f"at {frame[time_key].iloc[row]}"
            )


def _shown(value: object) -> str:
    """A cell as the user wrote it: strings quoted, numbers plain."""
    return repr(value) if isinstance(value, str) else str(value)
