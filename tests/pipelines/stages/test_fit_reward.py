import json
import warnings

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from cli.main import app
from pipelines.stages.config import FitRewardConfig
from pipelines.stages.fit_reward import run_fit_reward
from tests.reward.trajectory_fixture import write_trajectory_run

SMALL = dict(embed_dim=16, feedforward_dim=32, n_layers=2, eval_every=100, learning_rate=3e-3, device="cpu")


def stay_deaths(run, split):
    return pd.read_parquet(run.split(split)).groupby("icustayid")["died"].first().to_numpy()


def test_fit_reward_preference_writes_the_reward_folder_and_beats_the_majority_label(tmp_path):
    run = write_trajectory_run(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = run_fit_reward(FitRewardConfig(steps=300, **SMALL), run, quiet=True)
    assert not [warning for warning in caught if "majority baseline" in str(warning.message)]
    folder = run.reward / "preference"
    for name in ("model.pt", "config.json", "metrics.csv", "metrics.json", "training_curve.png"):
        assert (folder / name).is_file()
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["majority_label"] == "good" and metrics["majority_accuracy"] < 0.8
    assert metrics["val_accuracy"] > metrics["majority_accuracy"] + 0.1
    assert metrics["val_macro_f1"] > metrics["majority_macro_f1"] + 0.2
    assert 0 <= metrics["val_calibration_error"] <= 1 and summary["best_step"] <= summary["steps_run"] <= 300
    # the majority baseline predicts train's death rate for every val stay
    train_death_rate, val_died = stay_deaths(run, "train").mean(), stay_deaths(run, "val")
    assert metrics["majority_log_loss"] == pytest.approx(
        -np.mean(np.where(val_died, np.log(train_death_rate), np.log(1 - train_death_rate)))
    )
    assert metrics["majority_brier"] == pytest.approx(2 * np.mean((val_died - train_death_rate) ** 2))
    assert (
        metrics["val_log_loss"] < metrics["majority_log_loss"]
        and metrics["val_brier"] < metrics["majority_brier"]
    )
    assert (
        metrics["val_auc"] > 0.7 and metrics["beats_majority_log_loss"] and metrics["beats_majority_macro_f1"]
    )
    assert metrics["selection_metric"] == "val_log_loss"
    history = pd.read_csv(folder / "metrics.csv")
    assert metrics["best_step"] == history.loc[history["val_log_loss"].idxmin(), "step"]
    assert metrics["val_log_loss"] == pytest.approx(history["val_log_loss"].min())
    state = torch.load(folder / "model.pt", weights_only=True)
    assert state["config"]["steps"] == 300
    stages = json.loads(run.manifest.read_text())["stages"]
    assert stages[-1]["stage"] == "fit-reward" and len(stages[-1]["inputs"]) == 2


@pytest.mark.parametrize("method", ["rrd-biased", "rrd-unbiased"])
def test_fit_reward_rrd(tmp_path, method):
    run = write_trajectory_run(tmp_path, n_train=80, n_val=30)
    summary = run_fit_reward(
        FitRewardConfig(method=method, steps=40, eval_every=20, device="cpu"), run, quiet=True
    )
    assert summary["method"] == method and (run.reward / method / "model.pt").is_file()
    assert "val_accuracy" not in summary and summary["selection_metric"] == "val_loss"
    history = pd.read_csv(run.reward / method / "metrics.csv")
    assert summary["best_step"] == history.loc[history["val_loss"].idxmin(), "step"]


def test_cli_without_data_exits_2_with_one_line(tmp_path):
    result = CliRunner().invoke(app, ["fit-reward", "--run", str(tmp_path), "--quiet"])
    assert result.exit_code == 2 and "sepsis-rl preprocess" in result.output
    result = CliRunner().invoke(
        app, ["fit-reward", "--run", str(tmp_path), "--eta1", "0.8", "--eta2", "0.55"]
    )
    assert result.exit_code == 2 and "eta1" in result.output and "Traceback" not in result.output


def test_a_model_no_better_than_the_majority_warns_in_the_summary(tmp_path):
    run = write_trajectory_run(tmp_path, n_train=60, n_val=40, n_test=5)
    # one tiny step: the predictions stay near their random start, about 1/3 for each label
    config = FitRewardConfig(steps=1, **{**SMALL, "learning_rate": 1e-6})
    with pytest.warns(
        UserWarning, match=r"not beat the majority baseline on val \(log-loss \d\.\d{4} vs \d\.\d{4}"
    ):
        summary = run_fit_reward(config, run, quiet=True)
    assert not summary["beats_majority_log_loss"]
    assert (
        json.loads((run.reward / "preference" / "metrics.json").read_text())["beats_majority_log_loss"]
        is False
    )


def test_cli_prints_the_warning_as_one_line_and_takes_the_new_options(tmp_path):
    write_trajectory_run(tmp_path, n_train=60, n_val=40, n_test=5)
    config = tmp_path / "reward.toml"
    config.write_text(
        "[fit_reward]\nembed_dim = 8\nfeedforward_dim = 16\nn_layers = 1\nlearning_rate = 1e-6\n"
    )
    result = CliRunner().invoke(
        app,
        [
            "fit-reward",
            "--run",
            str(tmp_path),
            "--config",
            str(config),
            "--steps",
            "1",
            "--selection-metric",
            "macro-f1",
            "--loss-weights",
            "class",
            "--sampling",
            "uniform",
            "--device",
            "cpu",
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output
    warning = [line for line in result.output.splitlines() if "majority baseline" in line]
    assert len(warning) == 1 and warning[0].startswith(
        "warning: fit-reward: the preference model does not beat"
    )
    assert "selection_metric: val_macro_f1" in result.output
    saved = json.loads((tmp_path / "reward" / "preference" / "config.json").read_text())
    assert (saved["selection_metric"], saved["loss_weights"], saved["sampling"]) == (
        "macro-f1",
        "class",
        "uniform",
    )
    result = CliRunner().invoke(app, ["fit-reward", "--run", str(tmp_path), "--selection-metric", "auc"])
    assert (
        result.exit_code == 2 and "--selection-metric" in result.output and "Traceback" not in result.output
    )


def test_refitting_a_method_says_it_replaces_the_model(tmp_path):
    run = write_trajectory_run(tmp_path, n_train=20, n_val=10, n_test=5)
    config = FitRewardConfig(method="rrd-biased", steps=5, **SMALL)
    with warnings.catch_warnings(record=True) as first:
        warnings.simplefilter("always")
        run_fit_reward(config, run, quiet=True)
    assert not [warning for warning in first if "replaces" in str(warning.message)]
    with pytest.warns(
        UserWarning, match=f"fit-reward: replaces the reward model in {run.reward / 'rrd-biased'}"
    ):
        run_fit_reward(config, run, quiet=True)
