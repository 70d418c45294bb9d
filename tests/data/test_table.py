import numpy as np
import pandas as pd
import pytest

from sepsis_rl.data.table import read_trajectories, require_state_columns, validate_trajectories
from sepsis_rl.errors import UserInputError


def small_table() -> pd.DataFrame:
    """Stay 7: three steps; stay 9: two."""
    return pd.DataFrame(
        {
            "icustayid": [7, 7, 7, 9, 9],
            "step": [0, 1, 2, 0, 1],
            "s_a": np.array([1.0, 2.0, 3.0, 4.0, 5.0], dtype=np.float32),
            "s_b": np.zeros(5, dtype=np.float32),
            "action": [0, 24, 3, 1, 2],
            "done": [False, False, True, False, True],
            "reward_terminal": [0.0, 0.0, 15.0, 0.0, -15.0],
            "iv_fluid": [np.nan, 1.0, 2.0, 3.0, 4.0],  # not declared: never checked
        }
    )


def test_a_valid_table_gives_its_state_columns_and_arrays():
    table = validate_trajectories(small_table(), "train.parquet", ["reward_terminal"])
    assert table.state_columns == ["s_a", "s_b"]
    assert table.stay_ids().tolist() == [7, 7, 7, 9, 9]
    assert table.states().dtype == np.float32 and table.states().shape == (5, 2)
    assert table.actions().tolist() == [0, 24, 3, 1, 2]
    assert table.done().tolist() == [False, False, True, False, True]
    assert table.values("reward_terminal").tolist() == [0.0, 0.0, 15.0, 0.0, -15.0]


def test_a_column_not_declared_is_neither_checked_nor_readable():
    table = validate_trajectories(small_table(), "train.parquet")
    with pytest.raises(ValueError, match="reward_terminal was not declared"):
        table.values("reward_terminal")


def set_value(column, row, value):
    def edit(frame):
        frame = frame.copy()
        frame[column] = frame[column].astype(type(value)) if isinstance(value, float) else frame[column]
        frame.loc[row, column] = value
        return frame

    return edit


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            set_value("s_a", 3, np.inf),
            "train.parquet: column s_a, stay 9: not a finite number (row 3; 1 bad rows in all)",
        ),
        (
            set_value("s_b", 1, np.nan),
            "train.parquet: column s_b, stay 7: not a finite number (row 1; 1 bad rows in all)",
        ),
        (
            set_value("reward_terminal", 4, -np.inf),
            "train.parquet: column reward_terminal, stay 9: not a finite number (row 4; 1 bad rows in all)",
        ),
        (
            set_value("done", 2, False),
            "train.parquet: column done, stay 7: must be true exactly on the last step of each stay "
            "(row 2; 1 bad rows in all)",
        ),
        (
            set_value("done", 0, True),
            "train.parquet: column done, stay 7: must be true exactly on the last step of each stay "
            "(row 0; 1 bad rows in all)",
        ),
        (
            set_value("step", 2, 3),
            "train.parquet: column step, stay 7: the steps of a stay must be 0, 1, 2, ... with no gap "
            "(row 2; 1 bad rows in all)",
        ),
        (
            lambda f: f.assign(step=[1, 2, 3, 0, 1]),
            "train.parquet: column step, stay 7: the steps of a stay must be 0, 1, 2, ... with no gap "
            "(row 0; 1 bad rows in all)",
        ),
        (
            lambda f: f.iloc[[0, 2, 1, 3, 4]].reset_index(drop=True),
            "train.parquet: column step, stay 7: the steps of a stay must be 0, 1, 2, ... with no gap "
            "(row 1; 2 bad rows in all)",
        ),
        (
            lambda f: f.iloc[[3, 4, 0, 1, 2]].reset_index(drop=True),
            "train.parquet: column icustayid, stay 7: rows not sorted by (icustayid, step) "
            "(row 2; 1 bad rows in all)",
        ),
        (
            set_value("action", 1, 25),
            "train.parquet: column action, stay 7: not an integer in 0..24 (row 1; 1 bad rows in all)",
        ),
        (
            set_value("action", 4, -1),
            "train.parquet: column action, stay 9: not an integer in 0..24 (row 4; 1 bad rows in all)",
        ),
        (
            set_value("action", 0, 2.5),
            "train.parquet: column action, stay 7: not an integer in 0..24 (row 0; 1 bad rows in all)",
        ),
        (
            lambda f: f.drop(columns=["done", "reward_terminal"]),
            "train.parquet: missing column(s) done, reward_terminal",
        ),
        (lambda f: f.drop(columns=["s_a", "s_b"]), "train.parquet: no state columns (s_<feature>)"),
        (lambda f: f.iloc[:0], "train.parquet: no rows"),
        (lambda f: f.assign(s_a="high"), "train.parquet: column s_a: not numeric"),
    ],
)
def test_each_broken_rule_is_one_line_naming_the_file_column_and_stay(edit, message):
    with pytest.raises(UserInputError) as error:
        validate_trajectories(edit(small_table()), "train.parquet", ["reward_terminal"])
    assert str(error.value).startswith(message)
    assert "\n" not in str(error.value)


def test_the_reader_reads_parquet_and_names_an_unreadable_file(tmp_path):
    path = tmp_path / "train.parquet"
    small_table().to_parquet(path)
    assert read_trajectories(path, ["reward_terminal"]).source == str(path)
    path.write_text("not parquet")
    with pytest.raises(UserInputError, match=f"^{path}: not a readable parquet file"):
        read_trajectories(path)


def test_splits_must_share_the_state_vector():
    train = validate_trajectories(small_table(), "train.parquet")
    val = validate_trajectories(
        small_table()[["icustayid", "step", "s_b", "s_a", "action", "done"]], "val.parquet"
    )
    require_state_columns([train], train.state_columns, "train.parquet")
    with pytest.raises(
        UserInputError, match=r"^val.parquet: state columns \(s_\*\) differ from those of train.parquet$"
    ):
        require_state_columns([val], train.state_columns, "train.parquet")
