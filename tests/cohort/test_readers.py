import numpy as np
import pandas as pd
import pytest

from sepsis_rl.cohort.readers import read_cohort, read_hourly, read_mimictable, require_outcome
from sepsis_rl.errors import UserInputError
from tests.features.cohort_fixture import hourly_stay


def hourly_file(tmp_path, frame=None, suffix=".csv"):
    frame = pd.concat([hourly_stay(1, 3), hourly_stay(2, 3)], ignore_index=True) if frame is None else frame
    path = tmp_path / f"cohort{suffix}"
    frame.to_csv(path, index=False) if suffix == ".csv" else frame.to_parquet(path, index=False)
    return path


def broken(change):
    frame = pd.concat([hourly_stay(1, 3), hourly_stay(2, 3)], ignore_index=True)
    frame = frame.astype({"HR": object, "charttime": object})
    change(frame)
    return frame


def test_a_valid_file_reads_with_typed_columns(tmp_path):
    for suffix in (".csv", ".parquet"):
        frame = read_hourly(hourly_file(tmp_path, suffix=suffix))
        assert len(frame) == 6 and frame["icustayid"].dtype == np.int64
        assert pd.api.types.is_datetime64_any_dtype(frame["charttime"])


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda f: f.drop(columns=["HR"], inplace=True), "missing required column 'HR'"),
        (
            lambda f: f.__setitem__("HR", [80, 80, "abc", 80, 80, 80]),
            "column 'HR' row 3: non-numeric value 'abc'",
        ),
        (
            lambda f: f.__setitem__("charttime", [f["charttime"][0]] * 2 + list(f["charttime"][2:])),
            "column 'charttime' row 2: duplicated",
        ),
        (
            lambda f: f.__setitem__("charttime", list(f["charttime"][[0, 2, 1]]) + list(f["charttime"][3:])),
            "column 'charttime' row 3: out of order",
        ),
        (
            lambda f: f.__setitem__(
                "charttime", ["2130-01-01 00:00", "yesterday"] + list(f["charttime"][2:])
            ),
            "column 'charttime' row 2: 'yesterday' is not a timestamp",
        ),
        (
            lambda f: f.__setitem__("input_hourly", [0, 0, 0, 0, -5, 0]),
            "column 'input_hourly' row 5: negative dose",
        ),
        (
            lambda f: f.__setitem__("max_dose_vaso", [0, -0.1, 0, 0, 0, 0]),
            "column 'max_dose_vaso' row 2: negative dose",
        ),
        (
            lambda f: f.__setitem__("icustayid", [1, 1, np.nan, 2, 2, 2]),
            "column 'icustayid' row 3: missing value",
        ),
        (
            lambda f: f.__setitem__("icustayid", [1, 1, 1.5, 2, 2, 2]),
            "column 'icustayid' row 3: 1.5 is not an integer",
        ),
        (lambda f: f.__setitem__("age", 65 * 365.25), "column 'age': median 23741.2 is outside 0..120 years"),
        (
            lambda f: f.__setitem__("Temp_C", [98.6, 99, 100, 98, 97, 98]),
            "column 'Temp_C': median 98.3 is outside 25..45",
        ),
    ],
)
def test_bad_hourly_input_names_file_column_and_first_bad_row(tmp_path, change, message):
    path = hourly_file(tmp_path, broken(change))
    with pytest.raises(UserInputError) as error:
        read_hourly(path)
    assert str(path) in str(error.value) and message in str(error.value)
    assert "\n" not in str(error.value)


def test_empty_files_and_unknown_suffix_or_format(tmp_path):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(UserInputError, match="empty.csv: empty file"):
        read_hourly(empty)
    header_only = tmp_path / "header.csv"
    header_only.write_text("icustayid,charttime\n")
    with pytest.raises(UserInputError, match="header.csv: empty file"):
        read_hourly(header_only)
    spreadsheet = tmp_path / "cohort.xlsx"
    spreadsheet.write_text("x")
    with pytest.raises(UserInputError, match="cohort.xlsx: unknown suffix '.xlsx'"):
        read_hourly(spreadsheet)
    with pytest.raises(UserInputError, match="missing.csv: not found"):
        read_hourly(tmp_path / "missing.csv")
    with pytest.raises(UserInputError, match="^format: unknown format 'wide'"):
        read_cohort(hourly_file(tmp_path), "wide")


def test_interleaved_stays_are_fine_and_kept(tmp_path):
    frame = pd.concat([hourly_stay(1, 3), hourly_stay(2, 3)], ignore_index=True).iloc[[0, 3, 1, 4, 2, 5]]
    assert len(read_hourly(hourly_file(tmp_path, frame))) == 6


def test_column_map_renames_user_columns_and_rejects_unknown_keys(tmp_path):
    path = hourly_file(
        tmp_path, broken(lambda f: f.rename(columns={"HR": "heart_rate", "icustayid": "stay"}, inplace=True))
    )
    mapping = tmp_path / "map.toml"
    mapping.write_text('HR = "heart_rate"\nicustayid = "stay"\n')
    assert read_hourly(path, mapping)["HR"].tolist() == [80.0] * 6
    mapping.write_text('HR = "heart_rate"\nheart_rate_mean = "stay"\n')
    with pytest.raises(UserInputError, match="map.toml: unknown key 'heart_rate_mean'"):
        read_hourly(path, mapping)
    mapping.write_text('HR = "pulse"\n')
    with pytest.raises(UserInputError, match="column 'pulse' \\(for HR\\) not in"):
        read_hourly(path, mapping)


def test_outcome_must_exist_and_be_binary(tmp_path):
    frame = read_hourly(hourly_file(tmp_path))
    with pytest.raises(UserInputError, match="missing outcome column 'mortality_90d'"):
        require_outcome(frame.drop(columns=["mortality_90d"]), "mortality_90d", "cohort.csv")
    frame.loc[4, "died_in_hosp"] = 2
    with pytest.raises(UserInputError, match="column 'died_in_hosp' row 5: 2.0 is not 0 or 1"):
        require_outcome(frame, "died_in_hosp", "cohort.csv")


def test_mimictable_needs_blocs_in_order(tmp_path):
    table = hourly_stay(1, 3).drop(columns=["input_hourly", "output_hourly"])
    table["charttime"] = [7200 * 1000 + 14400 * k for k in range(3)]
    table["bloc"] = [1, 2, 3]
    table["input_4hourly"] = 0.0
    table["output_4hourly"] = 400.0
    path = tmp_path / "mimictable.csv"
    table.to_csv(path, index=False)
    assert read_mimictable(path)["bloc"].tolist() == [1, 2, 3]
    table["bloc"] = [1, 3, 3]
    table.to_csv(path, index=False)
    with pytest.raises(UserInputError, match="column 'bloc' row 3: duplicated"):
        read_mimictable(path)
    table.drop(columns=["bloc"]).to_csv(path, index=False)
    with pytest.raises(UserInputError, match="missing required column 'bloc'"):
        read_mimictable(path)
