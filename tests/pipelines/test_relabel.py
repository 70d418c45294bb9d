import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from cli.main import app
from pipelines.fit_reward import FitRewardConfig, run_fit_reward
from pipelines.relabel import RelabelConfig, run_relabel
from sepsis_rl.errors import UserInputError
from tests.reward.trajectory_fixture import write_trajectory_run

SMALL = dict(embed_dim=16, feedforward_dim=32, n_layers=2, eval_every=20, steps=40, device="cpu")


def test_relabel_adds_every_fitted_reward_beside_the_original_columns(tmp_path):
    run = write_trajectory_run(tmp_path, n_train=80, n_val=30, n_test=20)
    run_fit_reward(FitRewardConfig(**SMALL), run, quiet=True)
    run_fit_reward(FitRewardConfig(method="rrd-unbiased", **SMALL), run, quiet=True)
    summary = run_relabel(RelabelConfig(device="cpu"), run, quiet=True)
    assert summary["methods"] == "preference, rrd-unbiased"
    for name in ("train", "val", "test"):
        original = pd.read_parquet(run.split(name))
        relabelled = pd.read_parquet(run.split(name, relabelled=True))
        pd.testing.assert_frame_equal(relabelled[original.columns], original)
        added = set(relabelled.columns) - set(original.columns)
        assert added == {"episodic_return", "preference_label", "reward_preference", "reward_rrd_unbiased",
                         "reward_ircr", "reward_uniform"}
        stay_return = relabelled["episodic_return"]
        np.testing.assert_allclose(stay_return, np.where(relabelled.groupby("icustayid")["died"].transform("first"),
                                                         -15.0, 15.0))
        preference = relabelled["reward_preference"]
        assert (np.sign(preference) == np.sign(stay_return)).all() and (preference.abs() <= 15).all()
        assert set(relabelled["reward_ircr"]) == {0.0, 1.0}
        np.testing.assert_allclose(relabelled.groupby("icustayid")["reward_uniform"].sum(),
                                   relabelled.groupby("icustayid")["episodic_return"].first())
        assert set(relabelled["preference_label"]) == {0, 2}
    assert json.loads(run.manifest.read_text())["stages"][-1]["stage"] == "relabel"


def test_relabel_uses_the_noised_training_returns_the_model_was_fitted_on(tmp_path):
    run = write_trajectory_run(tmp_path, n_train=60, n_val=20, n_test=20)
    run_fit_reward(FitRewardConfig(method="rrd-biased", noise=5.0, **SMALL), run, quiet=True)
    run_relabel(RelabelConfig(device="cpu"), run, quiet=True)
    train = pd.read_parquet(run.split("train", relabelled=True))
    test = pd.read_parquet(run.split("test", relabelled=True))
    assert train["episodic_return"].nunique() > 2
    assert train["episodic_return"].min() == pytest.approx(-15) and train["episodic_return"].max() == pytest.approx(15)
    assert set(test["episodic_return"]) <= {-15.0, 15.0}  # val and test stay clean


def test_models_fitted_on_different_returns_are_refused(tmp_path):
    run = write_trajectory_run(tmp_path, n_train=40, n_val=20, n_test=20)
    run_fit_reward(FitRewardConfig(method="rrd-biased", **SMALL), run, quiet=True)
    run_fit_reward(FitRewardConfig(method="rrd-unbiased", noise=3.0, **SMALL), run, quiet=True)
    with pytest.raises(UserInputError, match="different episodic returns"):
        run_relabel(RelabelConfig(device="cpu"), run, quiet=True)


def test_cli_relabel_before_fit_reward_exits_2(tmp_path):
    write_trajectory_run(tmp_path, n_train=5, n_val=5, n_test=5)
    result = CliRunner().invoke(app, ["relabel", "--run", str(tmp_path)])
    assert result.exit_code == 2 and "sepsis-rl fit-reward" in result.output


def test_cli_fit_reward_then_relabel_with_a_config_file(tmp_path):
    write_trajectory_run(tmp_path, n_train=30, n_val=10, n_test=10)
    config = tmp_path / "reward.toml"
    config.write_text("[fit_reward]\nembed_dim = 8\nfeedforward_dim = 16\nn_layers = 1\neval_every = 5\n")
    runner = CliRunner()
    fitted = runner.invoke(app, ["fit-reward", "--run", str(tmp_path), "--config", str(config), "--steps", "10",
                                 "--device", "cpu", "--quiet"])
    assert fitted.exit_code == 0, fitted.output
    assert "steps_run: 10" in fitted.output and "val_macro_f1" in fitted.output
    saved = json.loads((tmp_path / "reward" / "preference" / "config.json").read_text())
    assert saved["embed_dim"] == 8 and saved["eval_every"] == 5 and saved["steps"] == 10
    relabelled = runner.invoke(app, ["relabel", "--run", str(tmp_path), "--device", "cpu", "--quiet"])
    assert relabelled.exit_code == 0, relabelled.output
    assert "methods: preference" in relabelled.output
    assert "reward_preference" in pd.read_parquet(tmp_path / "data" / "relabelled" / "val.parquet").columns
