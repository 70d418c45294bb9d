import json

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from cli.main import app
from pipelines.run.reward_models import load_reward_model
from pipelines.stages.config import FitRewardConfig, RelabelConfig
from pipelines.stages.fit_reward import run_fit_reward
from pipelines.stages.relabel import run_relabel
from sepsis_rl.data.table import validate_trajectories
from sepsis_rl.data.views import trajectory_batch
from sepsis_rl.errors import UserInputError
from tests.reward.trajectory_fixture import write_trajectory_run

# these fits are a few steps long: that they do not beat the majority label is expected here
pytestmark = pytest.mark.filterwarnings("ignore:fit-reward.*majority baseline:UserWarning")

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
        assert added == {
            "episodic_return",
            "preference_label",
            "reward_preference",
            "reward_preference_norm",
            "reward_rrd_unbiased",
            "reward_ircr",
            "reward_uniform",
        }
        stay_return = relabelled["episodic_return"]
        np.testing.assert_allclose(
            stay_return, np.where(relabelled.groupby("icustayid")["died"].transform("first"), -15.0, 15.0)
        )
        preference = relabelled["reward_preference"]
        assert (np.sign(preference) == np.sign(stay_return)).all() and (preference.abs() <= 15).all()
        length = relabelled.groupby("icustayid")["step"].transform("size")
        np.testing.assert_allclose(relabelled["reward_preference_norm"], preference / length)
        assert set(relabelled["reward_ircr"]) == {0.0, 1.0}
        np.testing.assert_allclose(
            relabelled.groupby("icustayid")["reward_uniform"].sum(),
            relabelled.groupby("icustayid")["episodic_return"].first(),
        )
        assert set(relabelled["preference_label"]) == {0, 2}
    assert json.loads(run.manifest.read_text())["stages"][-1]["stage"] == "relabel"


def test_a_stays_length_normalised_preference_reward_sums_to_r_ep_times_its_trajectory_probability(tmp_path):
    run = write_trajectory_run(tmp_path, n_train=60, n_val=20, n_test=20)
    run_fit_reward(FitRewardConfig(**SMALL), run, quiet=True)
    run_relabel(RelabelConfig(device="cpu"), run, quiet=True)
    test = pd.read_parquet(run.split("test", relabelled=True))
    model = load_reward_model(run.reward / "preference", torch.device("cpu"))
    probabilities = model.predict_trajectory_proba(trajectory_batch(validate_trajectories(test, "test")))
    per_stay = test.groupby("icustayid", sort=False).agg(
        summed=("reward_preference_norm", "sum"),
        summed_eq_11=("reward_preference", "sum"),
        steps=("step", "size"),
        episodic_return=("episodic_return", "first"),
        label=("preference_label", "first"),
    )
    own = probabilities[np.arange(len(per_stay)), per_stay["label"].to_numpy()]
    np.testing.assert_allclose(per_stay["summed"], per_stay["episodic_return"] * own, rtol=1e-5)
    assert (per_stay["summed"].abs() <= 15).all()
    # under eq. 11 itself the sum grows with the stay's length: up to T * 15
    eq_11 = per_stay["summed_eq_11"].abs()
    assert (eq_11 > 15).any() and (eq_11 <= 15 * per_stay["steps"]).all()


def test_relabel_uses_the_noised_training_returns_the_model_was_fitted_on(tmp_path):
    run = write_trajectory_run(tmp_path, n_train=60, n_val=20, n_test=20)
    run_fit_reward(FitRewardConfig(method="rrd-biased", noise=5.0, **SMALL), run, quiet=True)
    run_relabel(RelabelConfig(device="cpu"), run, quiet=True)
    train = pd.read_parquet(run.split("train", relabelled=True))
    test = pd.read_parquet(run.split("test", relabelled=True))
    assert train["episodic_return"].nunique() > 2
    assert train["episodic_return"].min() == pytest.approx(-15) and train[
        "episodic_return"
    ].max() == pytest.approx(15)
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
    fitted = runner.invoke(
        app,
        [
            "fit-reward",
            "--run",
            str(tmp_path),
            "--config",
            str(config),
            "--steps",
            "10",
            "--device",
            "cpu",
            "--quiet",
        ],
    )
    assert fitted.exit_code == 0, fitted.output
    assert "steps_run: 10" in fitted.output and "val_macro_f1" in fitted.output
    saved = json.loads((tmp_path / "reward" / "preference" / "config.json").read_text())
    assert saved["embed_dim"] == 8 and saved["eval_every"] == 5 and saved["steps"] == 10
    relabelled = runner.invoke(app, ["relabel", "--run", str(tmp_path), "--device", "cpu", "--quiet"])
    assert relabelled.exit_code == 0, relabelled.output
    assert "methods: preference" in relabelled.output
    assert "reward_preference" in pd.read_parquet(tmp_path / "data" / "relabelled" / "val.parquet").columns


def test_a_reward_model_of_data_preprocessed_again_is_refused(tmp_path):
    """fit-reward records the run's data; after preprocess --force on another cohort, relabel
    refuses the old model (one line naming the refit), and relabels again once it is refit."""
    from pipelines.run.artifacts import RunFolder
    from pipelines.stages.config import PreprocessConfig
    from pipelines.stages.preprocess import run_preprocess
    from tests.features.cohort_fixture import hourly_cohort

    run = RunFolder(tmp_path / "run")
    for name, seed in (("a", 0), ("b", 1)):
        hourly_cohort(30, seed=seed).to_csv(tmp_path / f"{name}.csv", index=False)
    run_preprocess(PreprocessConfig(input=tmp_path / "a.csv"), run, quiet=True)
    rrd = FitRewardConfig(method="rrd-biased", **SMALL)
    run_fit_reward(rrd, run, quiet=True)
    with pytest.warns(UserWarning, match="preprocess --force: .*reward stay"):
        run_preprocess(PreprocessConfig(input=tmp_path / "b.csv", force=True), run, quiet=True)
    result = CliRunner().invoke(app, ["relabel", "--run", str(run.root), "--device", "cpu", "--quiet"])
    assert result.exit_code == 2 and len(result.output.strip().splitlines()) == 1, result.output
    assert (
        f"{run.reward / 'rrd-biased'}: learnt from the data of run {run.root} before it was preprocessed again"
        in (result.output)
    )
    assert f"sepsis-rl fit-reward --method rrd-biased --run {run.root}" in result.output
    assert not run.relabelled.exists()
    with pytest.warns(UserWarning, match="fit-reward: replaces the reward model"):
        run_fit_reward(rrd, run, quiet=True)
    assert run_relabel(RelabelConfig(device="cpu"), run, quiet=True)["methods"] == "rrd-biased"
