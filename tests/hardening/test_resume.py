"""fit-reward --resume: a fit resumed from any checkpoint ends exactly as the uninterrupted fit."""

import io

import numpy as np
import pytest
import torch

from pipelines.stages.config import FitRewardConfig
from pipelines.stages.fit_reward import run_fit_reward
from sepsis_rl.data.episodic import episodic_return
from sepsis_rl.data.table import validate_trajectories
from sepsis_rl.data.views import trajectory_batch
from sepsis_rl.errors import UserInputError
from sepsis_rl.reward.config import PreferenceConfig, RRDConfig
from sepsis_rl.reward.preference import PreferenceRewardModel
from sepsis_rl.reward.rrd import RRDRewardModel
from tests.reward.trajectory_fixture import trajectory_table, write_trajectory_run

TINY = dict(steps=30, eval_every=10, patience=50, batch_size=8)
MODELS = {
    "preference": lambda: PreferenceRewardModel(
        PreferenceConfig(**TINY, embed_dim=8, feedforward_dim=16, n_layers=1), 25
    ),
    "rrd": lambda: RRDRewardModel(RRDConfig(**TINY, hidden_dim=16, n_samples=4), 25),
}


def data():
    train, val = trajectory_table(40, seed=0), trajectory_table(20, seed=1, first_id=1000)
    return [
        (trajectory_batch(validate_trajectories(f, "table")), episodic_return(f, "terminal"))
        for f in (train, val)
    ]


def through_file(state):
    """The state as the pipeline stores it: torch.save, then torch.load(weights_only=True)."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


@pytest.mark.parametrize("name", MODELS)
def test_a_fit_resumed_from_each_checkpoint_ends_as_the_uninterrupted_one(name):
    (train, train_return), val = data()
    states = []
    whole = MODELS[name]().fit(train, train_return, val=val, on_checkpoint=states.append)
    assert [state["done"] for state in states] == [10, 20, 30]
    for state in states[:2]:
        resumed = MODELS[name]().fit(train, train_return, val=val, resume_from=through_file(state))
        assert resumed.history_ == whole.history_ and resumed.best_step_ == whole.best_step_
        for key, tensor in whole.network_.state_dict().items():
            assert torch.equal(resumed.network_.state_dict()[key], tensor), key


@pytest.mark.filterwarnings("ignore:fit-reward")
def test_resume_refuses_a_checkpoint_of_other_settings_or_data(tmp_path):
    run = write_trajectory_run(tmp_path / "run", n_train=40, n_val=20, n_test=10)
    settings = dict(steps=40, eval_every=20, embed_dim=8, feedforward_dim=16, n_layers=1, device="cpu")
    run_fit_reward(FitRewardConfig(**settings), run, quiet=True)
    checkpoint = run.reward / ".checkpoints" / "preference.pt"
    assert checkpoint.is_file()
    with pytest.raises(UserInputError, match="--resume: .*preference.pt was written with other settings"):
        run_fit_reward(FitRewardConfig(**{**settings, "eta1": 0.2}, resume=True), run, quiet=True)
    frame = trajectory_table(40, seed=7)  # preprocess run again on other data
    frame.to_parquet(run.split("train"), index=False)
    with pytest.raises(UserInputError, match="other settings"):
        run_fit_reward(FitRewardConfig(**settings, resume=True), run, quiet=True)
    checkpoint.write_bytes(b"not a checkpoint")
    with pytest.raises(UserInputError, match="is not a readable checkpoint"):
        run_fit_reward(FitRewardConfig(**settings, resume=True), run, quiet=True)


@pytest.mark.filterwarnings("ignore:fit-reward")
def test_resume_of_a_finished_fit_rewrites_the_same_model(tmp_path):
    run = write_trajectory_run(tmp_path / "run", n_train=40, n_val=20, n_test=10)
    settings = dict(steps=40, eval_every=20, embed_dim=8, feedforward_dim=16, n_layers=1, device="cpu")
    run_fit_reward(FitRewardConfig(**settings), run, quiet=True)
    first = torch.load(run.reward / "preference" / "model.pt", weights_only=True)["network"]
    run_fit_reward(FitRewardConfig(**settings, resume=True), run, quiet=True)
    again = torch.load(run.reward / "preference" / "model.pt", weights_only=True)["network"]
    assert all(np.array_equal(first[key].numpy(), again[key].numpy()) for key in first)
