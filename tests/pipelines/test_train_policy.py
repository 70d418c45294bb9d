import json
from contextlib import contextmanager

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from cli.main import app
from pipelines import train_policy as stage
from pipelines.artifacts import RunFolder
from pipelines.preprocess import PreprocessConfig, run_preprocess
from pipelines.train_policy import TrainPolicyConfig, run_train_policy
from sepsis_rl.policy import load_policy
from tests.features.cohort_fixture import hourly_cohort

FAST = {"learning_rate": 1e-3, "log_every": 10, "checkpoint_every": 20}


@pytest.fixture(scope="module")
def preprocessed(tmp_path_factory):
    """A run folder after `preprocess` on 40 random hourly stays."""
    folder = tmp_path_factory.mktemp("policy-run")
    hourly_cohort(40, seed=0).to_csv(folder / "cohort.csv", index=False)
    run = RunFolder(folder / "run")
    run_preprocess(PreprocessConfig(input=folder / "cohort.csv"), run, quiet=True)
    return run


def fresh_run(preprocessed, tmp_path):
    """A copy of the preprocessed run, so each test writes its own policies and manifest."""
    run = RunFolder(tmp_path / "run")
    (run.data).mkdir(parents=True)
    for path in preprocessed.data.iterdir():
        (run.data / path.name).write_bytes(path.read_bytes())
    return run


def test_cli_trains_stacked_seeds_into_one_folder_each(preprocessed, tmp_path):
    run = fresh_run(preprocessed, tmp_path)
    config = tmp_path / "train.toml"
    config.write_text("[train_policy.algo_config]\nlearning_rate = 1e-3\nlog_every = 10\n")
    result = CliRunner().invoke(app, ["train-policy", "--run", str(run.root), "--algo", "d3qn", "--reward", "terminal",
                                      "--steps", "30", "--seeds", "0,1", "--config", str(config), "--quiet"])
    assert result.exit_code == 0, result.output
    for seed in (0, 1):
        folder = run.policies / f"d3qn-terminal-s{seed}"
        assert {"weights.pt", "config.json", "training.json", "curve.csv", "curve.png"} <= {p.name for p in folder.iterdir()}
        curve = pd.read_csv(folder / "curve.csv")
        assert curve["step"].tolist() == [10, 20, 30] and {"loss", "mean_q"} <= set(curve.columns)
        training = json.loads((folder / "training.json").read_text())
        assert training["state_columns"][0].startswith("s_") and training["reward_column"] == "reward_terminal"
        policy = load_policy(folder)
        states = pd.read_parquet(run.split("train"))[training["state_columns"]].to_numpy(np.float32)
        assert policy.q_values(states).shape == (len(states), 25)
    manifest = json.loads(run.manifest.read_text())
    assert manifest["stages"][-1]["stage"] == "train-policy"


def test_resume_after_an_interruption_ends_with_the_uninterrupted_weights(preprocessed, tmp_path, monkeypatch):
    settings = dict(algo="d3qn-ec", reward="hand", steps=60, algo_config=FAST)
    straight = fresh_run(preprocessed, tmp_path / "straight")
    run_train_policy(TrainPolicyConfig(**settings), straight, quiet=True)

    interrupted = fresh_run(preprocessed, tmp_path / "interrupted")
    real_progress_bar = stage.progress_bar

    @contextmanager
    def stopping_bar(description, total, quiet=False):
        def update(done, total=None, **metrics):
            if done >= 50:
                raise KeyboardInterrupt  # after the checkpoint of step 40
        yield update

    monkeypatch.setattr(stage, "progress_bar", stopping_bar)
    with pytest.raises(KeyboardInterrupt):
        run_train_policy(TrainPolicyConfig(**settings), interrupted, quiet=True)
    assert not (interrupted.policies / "d3qn-ec-hand-s0").exists()
    monkeypatch.setattr(stage, "progress_bar", real_progress_bar)
    checkpoint = torch.load(next((interrupted.policies / ".checkpoints").iterdir()), weights_only=True)
    assert checkpoint["step"] == 40
    run_train_policy(TrainPolicyConfig(**settings, resume=True), interrupted, quiet=True)

    def weights(run):
        return torch.load(run.policies / "d3qn-ec-hand-s0" / "weights.pt", weights_only=True)

    for name, tensor in weights(straight).items():
        assert torch.equal(tensor, weights(interrupted)[name]), name
    assert (pd.read_csv(straight.policies / "d3qn-ec-hand-s0" / "curve.csv")
            .equals(pd.read_csv(interrupted.policies / "d3qn-ec-hand-s0" / "curve.csv")))


def test_learned_rewards_come_from_the_relabelled_table(preprocessed, tmp_path):
    run = fresh_run(preprocessed, tmp_path)
    result = CliRunner().invoke(app, ["train-policy", "--run", str(run.root), "--reward", "preference", "--quiet"])
    assert result.exit_code == 2 and "relabel" in result.output and "Traceback" not in result.output
    table = pd.read_parquet(run.split("train"))
    run.relabelled.mkdir(parents=True)
    table.assign(reward_preference=table["reward_terminal"] / 2).to_parquet(run.split("train", relabelled=True))
    summary = run_train_policy(TrainPolicyConfig(algo="bc", reward="preference", steps=20, algo_config=FAST), run,
                               quiet=True)
    assert "reward_preference" in summary["reward"]
    training = json.loads((run.policies / "bc-preference-s0" / "training.json").read_text())
    assert training["data"].endswith("relabelled/train.parquet")
    result = CliRunner().invoke(app, ["train-policy", "--run", str(run.root), "--reward", "ircr", "--quiet"])
    assert result.exit_code == 2 and "reward_ircr" in result.output


def test_unstacked_algorithms_fit_each_seed(preprocessed, tmp_path):
    run = fresh_run(preprocessed, tmp_path)
    summary = run_train_policy(TrainPolicyConfig(algo="fqi-rf", reward="terminal", seeds=[3, 4], steps=2,
                                                 algo_config={"n_trees": 5}), run, quiet=True)
    assert "seed 4 final" in summary
    first, second = (load_policy(run.policies / f"fqi-rf-terminal-s{seed}") for seed in (3, 4))
    states = np.random.default_rng(0).normal(size=(20, first.state_dim_)).astype(np.float32)
    assert not np.allclose(first.q_values(states), second.q_values(states))


@pytest.mark.parametrize("arguments, message", [
    (["--seeds", "0,x"], "--seeds"),
    (["--seed", "1", "--seeds", "0,1"], "--seed and --seeds"),
    (["--algo", "dqn"], "algo"),
    (["--steps", "0"], "steps"),
    (["--data", "missing.parquet"], "--data missing.parquet: not found"),
    (["--device", "tpu"], "--device"),
])
def test_bad_options_are_one_line_and_exit_2(preprocessed, tmp_path, arguments, message):
    run = fresh_run(preprocessed, tmp_path)
    result = CliRunner().invoke(app, ["train-policy", "--run", str(run.root), "--reward", "terminal", "--quiet",
                                      *arguments])
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_tabular_q_ignores_steps_and_bad_algorithm_settings_are_one_line(preprocessed, tmp_path):
    run = fresh_run(preprocessed, tmp_path)
    run_train_policy(TrainPolicyConfig(algo="tabular-q", reward="terminal", steps=5, algo_config={"n_clusters": 5}),
                     run, quiet=True)
    assert (run.policies / "tabular-q-terminal-s0" / "weights.pt").is_file()
    config = tmp_path / "bad.toml"
    config.write_text("[train_policy.algo_config]\nmu = -1\n")
    result = CliRunner().invoke(app, ["train-policy", "--run", str(run.root), "--reward", "terminal", "--config",
                                      str(config), "--quiet"])
    assert result.exit_code == 2 and "algo_config of d3qn-ec: mu" in result.output, result.output
