"""The one reader and validator of the trajectory table.

Every stage reads its tables through `read_trajectories`, declaring the columns it needs beyond
those every view reads (the stay, step, action, done and state columns), so one table passes or
fails the same rules at every stage:

- rows sorted by (icustayid, step), each stay's steps 0, 1, 2, ... with no gap;
- `done` true exactly on each stay's last step;
- `action` an integer in 0..24;
- a finite number (no NaN, no inf) in every state column and every declared column.

A table that breaks a rule raises one `UserInputError` line naming the file, the column and the
first stay at fault.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from sepsis_rl.actions import N_ACTIONS
from sepsis_rl.data.schema import ACTION_COLUMN, DONE_COLUMN, STAY_COLUMN, STEP_COLUMN, state_columns
from sepsis_rl.errors import UserInputError

KEY_COLUMNS = (STAY_COLUMN, STEP_COLUMN, ACTION_COLUMN, DONE_COLUMN)


@dataclass(frozen=True)
class TrajectoryTable:
    """A validated trajectory table; `columns` are those checked besides the key and state columns."""

    frame: pd.DataFrame
    source: str  # the file every error names
    state_columns: list[str]
    columns: tuple[str, ...]

    def stay_ids(self) -> np.ndarray:
        return self.frame[STAY_COLUMN].to_numpy(np.int64)

    def states(self) -> np.ndarray:
        return self.frame[self.state_columns].to_numpy(np.float32)

    def actions(self) -> np.ndarray:
        return self.frame[ACTION_COLUMN].to_numpy(np.int64)

    def done(self) -> np.ndarray:
        return self.frame[DONE_COLUMN].to_numpy(bool)

    def values(self, column: str) -> np.ndarray:
        """A declared column as float64; asking for an undeclared one is a bug of the caller."""
        if column not in self.columns:
            raise ValueError(f"{column} was not declared when {self.source} was read")
        return self.frame[column].to_numpy(np.float64)


def read_trajectories(path: Path, columns: Sequence[str] = ()) -> TrajectoryTable:
    """The trajectory table at `path`, validated with the `columns` its reader needs."""
    try:
        frame = pd.read_parquet(path)
    except (OSError, ValueError) as error:  # pyarrow's ArrowInvalid is a ValueError
        raise UserInputError(f"{path}: not a readable parquet file ({str(error).splitlines()[0]})") from None
    return validate_trajectories(frame, str(path), columns)


def validate_trajectories(frame: pd.DataFrame, source: str, columns: Sequence[str] = ()) -> TrajectoryTable:
    """`frame` as a TrajectoryTable if it keeps the rules above, else a UserInputError."""
    columns = tuple(dict.fromkeys(columns))
    missing = [name for name in (*KEY_COLUMNS, *columns) if name not in frame.columns]
    if missing:
        raise UserInputError(f"{source}: missing column(s) {', '.join(missing)}")
    if frame.empty:
        raise UserInputError(f"{source}: no rows")
    states = state_columns(frame.columns)
    if not states:
        raise UserInputError(f"{source}: no state columns (s_<feature>); is it a table from preprocess?")
    check = _Checker(frame, source)
    for name in (STAY_COLUMN, STEP_COLUMN):
        check.rows(name, ~np.isfinite(check.numbers(name)), "not a finite number")
    stays, steps = frame[STAY_COLUMN].to_numpy(np.float64), frame[STEP_COLUMN].to_numpy(np.float64)
    check.rows(STAY_COLUMN, np.r_[False, stays[1:] < stays[:-1]], "rows not sorted by (icustayid, step)")
    first_of_stay = np.r_[True, stays[1:] != stays[:-1]]
    expected_step = np.where(first_of_stay, 0.0, np.r_[0.0, steps[:-1] + 1])
    check.rows(STEP_COLUMN, steps != expected_step, "the steps of a stay must be 0, 1, 2, ... with no gap")
    actions = check.numbers(ACTION_COLUMN)
    check.rows(
        ACTION_COLUMN,
        ~np.isfinite(actions) | (actions < 0) | (actions >= N_ACTIONS) | (actions != np.round(actions)),
        f"not an integer in 0..{N_ACTIONS - 1}",
    )
    done = check.numbers(DONE_COLUMN)
    last_of_stay = np.r_[first_of_stay[1:], True]
    check.rows(DONE_COLUMN, done != last_of_stay, "must be true exactly on the last step of each stay")
    for name in (*states, *[name for name in columns if name not in KEY_COLUMNS]):
        check.rows(name, ~np.isfinite(check.numbers(name)), "not a finite number")
    return TrajectoryTable(frame, source, states, columns)


def require_state_columns(tables: Iterable[TrajectoryTable], state_columns: Sequence[str], of: str) -> None:
    """Each table must hold the state vector `state_columns` (that of `of`): what is fitted on one
    table reads the others by position."""
    for table in tables:
        if table.state_columns != list(state_columns):
            raise UserInputError(f"{table.source}: state columns (s_*) differ from those of {of}")


class _Checker:
    """Raises the one-line error of the first bad row, naming its stay."""

    def __init__(self, frame: pd.DataFrame, source: str):
        self.frame, self.source = frame, source

    def numbers(self, column: str) -> np.ndarray:
        values = self.frame[column]
        if not (pd.api.types.is_numeric_dtype(values) or pd.api.types.is_bool_dtype(values)):
            raise UserInputError(f"{self.source}: column {column}: not numeric ({values.dtype})")
        return values.to_numpy(np.float64, na_value=np.nan)

    def rows(self, column: str, bad: np.ndarray, problem: str) -> None:
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            stay = self.frame[STAY_COLUMN].iloc[row]
            raise UserInputError(
                f"{self.source}: column {column}, stay {stay}: {problem} "
                f"(row {row}; {int(bad.sum())} bad rows in all)"
            )
