"""Errors a user can cause end in one line on stderr that names the file or flag, and exit code 2."""

import errno
from pathlib import Path

import pandas as pd
from typer.testing import CliRunner

from cli.main import app
from sepsis_rl.cohort.readers import read_hourly
from sepsis_rl.files import TEMPORARY_GLOB
from tests.features.cohort_fixture import hourly_stay


def cohort_csv(tmp_path, stays=8, **columns):
    """A valid hourly cohort of `stays` stays of 12 hours with varied doses; `columns` override one
    column of every row."""
    frame = pd.concat(
        [hourly_stay(stay, 12, died=stay % 2) for stay in range(1, stays + 1)], ignore_index=True
    )
    frame["input_hourly"] = frame.index % 3 * 100.0
    frame["max_dose_vaso"] = frame.index % 4 * 0.05
    for column, value in columns.items():
        frame[column] = value
    path = tmp_path / "cohort.csv"
    frame.to_csv(path, index=False)
    return path


def one_line_error(arguments, *expected):
    """Run the CLI; it exits 2 with one `error:` line on stderr holding every `expected` text."""
    result = CliRunner().invoke(app, [str(argument) for argument in arguments])
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for text in expected:
        assert text in lines[0], lines[0]
    return lines[0]


def test_time_zones_across_a_daylight_saving_change_read_as_utc(tmp_path):
    frame = hourly_stay(1, 3)
    frame["charttime"] = [
        "2154-11-05 00:30:00-04:00",
        "2154-11-05 01:30:00-04:00",
        "2154-11-05 01:30:00-05:00",
    ]
    path = tmp_path / "tz.csv"
    frame.to_csv(path, index=False)
    times = read_hourly(path)["charttime"]
    assert times.tolist() == [
        pd.Timestamp("2154-11-05 04:30"),
        pd.Timestamp("2154-11-05 05:30"),
        pd.Timestamp("2154-11-05 06:30"),
    ]


def test_preprocess_reads_a_cohort_whose_utc_offset_changes(tmp_path):
    path = cohort_csv(tmp_path)
    frame = pd.read_csv(path)
    offset = (frame["icustayid"] > 4).map({False: "-04:00", True: "-05:00"})  # before and after the change
    frame["charttime"] = frame["charttime"] + offset
    frame.to_csv(path, index=False)
    result = CliRunner().invoke(app, ["preprocess", "--input", str(path), "--run", str(tmp_path / "run")])
    assert result.exit_code == 0, result.output
    assert "stays kept: 8" in result.stdout


def test_epoch_seconds_read_and_other_time_formats_name_the_expected_one(tmp_path):
    frame = hourly_stay(1, 3)
    epoch_seconds = (frame["charttime"] - pd.Timestamp("1970-01-01")) // pd.Timedelta("1s")
    frame["charttime"] = epoch_seconds
    frame.to_csv(tmp_path / "seconds.csv", index=False)
    assert read_hourly(tmp_path / "seconds.csv")["charttime"].iloc[1] == pd.Timestamp("2130-01-01 01:00")
    frame["charttime"] = epoch_seconds * 1000
    frame.to_csv(tmp_path / "milliseconds.csv", index=False)
    one_line_error(
        ["preprocess", "--input", tmp_path / "milliseconds.csv", "--run", tmp_path / "run"],
        "milliseconds.csv: column 'charttime' row 1",
        "YYYY-MM-DD HH:MM",
        "epoch seconds",
    )
    frame["charttime"] = ["13/01/2130 00:00", "13/01/2130 01:00", "13/01/2130 02:00"]
    frame.to_csv(tmp_path / "dmy.csv", index=False)
    one_line_error(
        ["preprocess", "--input", tmp_path / "dmy.csv", "--run", tmp_path / "run"],
        "column 'charttime' row 1: '13/01/2130 00:00' is not a timestamp in the expected format (YYYY-MM-DD",
    )


def test_an_implausible_dose_names_its_column_and_range(tmp_path):
    path = cohort_csv(tmp_path, input_hourly=1e308)
    one_line_error(
        ["preprocess", "--input", path, "--run", tmp_path / "run"],
        "column 'input_hourly' row 1: 1e+308 is out of range (plausible: 0..20000 mL in the hour)",
    )


def test_a_directory_as_config_or_input_is_said_to_be_one(tmp_path):
    folder = tmp_path / "folder"
    folder.mkdir()
    one_line_error(["preprocess", "--config", folder, "--run", tmp_path / "run"], f"{folder}: is a directory")
    one_line_error(
        ["preprocess", "--input", folder, "--run", tmp_path / "run"], "--input", f"{folder}: is a directory"
    )
    one_line_error(
        ["train-policy", "--data", folder, "--run", tmp_path / "run"], f"--data {folder}: is a directory"
    )


def test_seed_options_say_their_syntax_and_name_the_flag_given(tmp_path):
    one_line_error(
        ["train-policy", "--seeds", "0-1000", "--run", tmp_path], "--seeds: '0-1000' is not a seed", "0,1,2"
    )
    for command in ("train-policy", "maze"):
        line = one_line_error([command, "--seed", "-1", "--run", tmp_path], "--seed: -1")
        assert "--seeds" not in line
        one_line_error([command, "--seed", "1", "--seeds", "0,1", "--run", tmp_path], "give one of them")


def test_train_policy_names_the_first_stage_missing(tmp_path):
    one_line_error(["train-policy", "--run", tmp_path], "train.parquet: not found", "sepsis-rl preprocess")
    (tmp_path / "data" / "relabelled").mkdir(parents=True)
    pd.DataFrame({"reward_hand": [0.0]}).to_parquet(tmp_path / "data" / "train.parquet")
    pd.DataFrame({"reward_preference": [0.0]}).to_parquet(tmp_path / "data" / "relabelled" / "train.parquet")
    one_line_error(
        ["train-policy", "--reward", "rrd-biased", "--run", tmp_path],
        "--reward rrd-biased: no rrd-biased reward model",
        "sepsis-rl fit-reward --method rrd-biased",
    )


def test_train_policy_data_that_is_not_parquet(tmp_path):
    table = tmp_path / "x.csv"
    table.write_text("a,b\n1,2\n")
    one_line_error(
        ["train-policy", "--data", table, "--run", tmp_path], f"--data {table}: not a .parquet file"
    )
    table = tmp_path / "x.parquet"
    table.write_text("a,b\n1,2\n")
    one_line_error(
        ["train-policy", "--data", table, "--run", tmp_path], f"{table}: not a readable parquet file"
    )


def test_a_full_disk_names_the_file_and_leaves_no_part_of_it(tmp_path, monkeypatch):
    def disk_full(frame, path, *args, **kwargs):
        with open(path, "wb") as handle:
            handle.write(b"PAR1 half a table")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pd.DataFrame, "to_parquet", disk_full)
    run = tmp_path / "run"
    line = one_line_error(
        ["preprocess", "--input", cohort_csv(tmp_path), "--run", run, "--quiet"], "No space left on device"
    )
    written = line.removeprefix("error: ").split(": cannot write it")[0]
    assert written.startswith(str(run)) and written.endswith(".parquet")
    assert not Path(written).exists()
    assert not list(run.rglob(TEMPORARY_GLOB))
