"""End to end on the simulator's synthetic cohort: preprocess -> fit-reward -> relabel."""

import json

import pandas as pd
import pytest

from pipelines.run.artifacts import RunFolder
from pipelines.stages.config import FitRewardConfig, PreprocessConfig, RelabelConfig
from pipelines.stages.fit_reward import run_fit_reward
from pipelines.stages.preprocess import run_preprocess
from pipelines.stages.relabel import run_relabel


@pytest.mark.slow
def test_preference_model_beats_the_majority_label_on_the_synthetic_cohorts_val(tmp_path):
    run = RunFolder(tmp_path)
    run_preprocess(PreprocessConfig(patients=2500, seed=0), run, quiet=True)
    run_fit_reward(FitRewardConfig(steps=1000, eval_every=250, device="cpu"), run, quiet=True)
    metrics = json.loads((run.reward / "preference" / "metrics.json").read_text())
    # deaths are a minority: always "good" is right for most stays, so the model must beat that
    # constant on what it cannot win, macro-F1 (the majority baseline's is about 0.47) and log-loss
    assert metrics["val_label_counts"]["bad"] > 0
    assert metrics["val_macro_f1"] > metrics["majority_macro_f1"] + 0.1
    assert metrics["val_log_loss"] < metrics["majority_log_loss"] and metrics["val_auc"] > 0.8
    run_relabel(RelabelConfig(device="cpu"), run, quiet=True)
    test = pd.read_parquet(run.split("test", relabelled=True))
    died = test.groupby("icustayid")["died"].first().astype(bool)
    credit = test.groupby("icustayid")["reward_preference"].mean()
    assert (credit[died] < 0).all() and (credit[~died] > 0).all()
