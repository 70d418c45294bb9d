"""One corpus of corrupted trajectory tables through every command that reads them: each exits with
code 2 and the same one-line error, naming the file, the column and the stay."""

import shutil
import warnings

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from cli.main import app
from pipelines.stages.config import FitRewardConfig
from pipelines.stages.fit_reward import run_fit_reward
from tests.reward.trajectory_fixture import write_trajectory_run


def stage_commands(root):
    """Every command that reads the training table, each on the run folder `root`."""
    return {
        "fit-reward": ["fit-reward", "--device", "cpu"],
        "relabel": ["relabel", "--device", "cpu"],
        "train-policy": ["train-policy", "--reward", "terminal", "--device", "cpu"],
        "evaluate": ["evaluate", "--device", "cpu"],
        "export": ["export", "--split", "train", "--reward", "terminal", "--out", str(root / "train.npz")],
    }


def first_row_of(frame: pd.DataFrame, stay_index: int) -> int:
    return int(np.flatnonzero(frame["icustayid"] == frame["icustayid"].unique()[stay_index])[0])


def inf_in_a_state_column(frame):
    row = first_row_of(frame, 2) + 1
    frame.loc[row, "s_HR"] = np.inf
    return (
        frame,
        f"column s_HR, stay {frame['icustayid'][row]}: not a finite number (row {row}; 1 bad rows in all)",
    )


def nan_in_a_state_column(frame):
    row = first_row_of(frame, 4)
    frame.loc[row, "s_MeanBP"] = np.nan
    return (
        frame,
        f"column s_MeanBP, stay {frame['icustayid'][row]}: not a finite number (row {row}; 1 bad rows in all)",
    )


def a_stay_without_its_done(frame):
    row = first_row_of(frame, 2) - 1  # the last step of the second stay
    frame.loc[row, "done"] = False
    problem = "must be true exactly on the last step of each stay"
    return frame, f"column done, stay {frame['icustayid'][row]}: {problem} (row {row}; 1 bad rows in all)"


def a_gap_in_the_steps(frame):
    row = first_row_of(frame, 1) + 1  # the second stay loses its step 1
    frame = frame.drop(index=row).reset_index(drop=True)
    problem = "the steps of a stay must be 0, 1, 2, ... with no gap"
    return frame, f"column step, stay {frame['icustayid'][row]}: {problem} (row {row}; 1 bad rows in all)"


def an_action_of_25(frame):
    row = first_row_of(frame, 3) + 2
    frame.loc[row, "action"] = 25
    return (
        frame,
        f"column action, stay {frame['icustayid'][row]}: not an integer in 0..24 (row {row}; 1 bad rows in all)",
    )


def unsorted_rows(frame):
    row = first_row_of(frame, 1)  # the second stay's steps 0 and 1 swapped
    frame = frame.iloc[[*range(row), row + 1, row, *range(row + 2, len(frame))]].reset_index(drop=True)
    problem = "the steps of a stay must be 0, 1, 2, ... with no gap"
    return frame, f"column step, stay {frame['icustayid'][row]}: {problem} (row {row}; 3 bad rows in all)"


CORRUPTIONS = [
    inf_in_a_state_column,
    nan_in_a_state_column,
    a_stay_without_its_done,
    a_gap_in_the_steps,
    an_action_of_25,
    unsorted_rows,
]


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory):
    """Trajectory tables and a fitted preference model (relabel loads it before reading tables)."""
    run = write_trajectory_run(tmp_path_factory.mktemp("clean"), n_train=30, n_val=10, n_test=10)
    config = FitRewardConfig(embed_dim=8, feedforward_dim=16, n_layers=1, eval_every=5, steps=5, device="cpu")
    with warnings.catch_warnings():  # a five-step model does not beat the majority baseline, nor need it
        warnings.simplefilter("ignore")
        run_fit_reward(config, run, quiet=True)
    return run.root


@pytest.mark.parametrize("corrupt", CORRUPTIONS, ids=lambda corrupt: corrupt.__name__)
def test_every_stage_gives_the_same_one_line_error_and_exit_2(clean_run, tmp_path, corrupt):
    root = shutil.copytree(clean_run, tmp_path / "run")
    table = root / "data" / "train.parquet"
    frame, problem = corrupt(pd.read_parquet(table))
    frame.to_parquet(table)
    expected = f"error: {table}: {problem}"
    for name, command in stage_commands(root).items():
        result = CliRunner().invoke(app, [*command, "--run", str(root), "--quiet"])
        assert result.exit_code == 2, (name, result.output)
        assert result.output.strip() == expected, name
