"""End to end on the simulator's synthetic cohort: preprocess -> fit-reward -> relabel."""

import json

import pandas as pd
import pytest

from pipelines.artifacts import RunFolder
from pipelines.fit_reward import FitRewardConfig, run_fit_reward
from pipelines.preprocess import PreprocessConfig, run_preprocess
from pipelines.relabel import RelabelConfig, run_relabel


@pytest.mark.slow
def test_preference_model_beats_the_majority_label_on_the_synthetic_cohorts_val(tmp_path):
    run = RunFolder(tmp_path)
    run_preprocess(PreprocessConfig(patients=2500, seed=0), run, quiet=True)
    run_fit_reward(FitRewardConfig(steps=1000, eval_every=250, device="cpu"), run, quiet=True)
    metrics = json.loads((run.reward / "preference" / "metrics.json").read_text())
    # deaths are a minority: the class-weighted model trades accuracy for the minority label, so
    # the comparison that means something is macro-F1 (the majority baseline's is about 0.47)
    assert metrics["val_label_counts"]["bad"] > 0
    assert metrics["val_macro_f1"] > metrics["majority_macro_f1"] + 0.1
    run_relabel(RelabelConfig(device="cpu"), run, quiet=True)
    test = pd.read_parquet(run.split("test", relabelled=True))
    died = test.groupby("icustayid")["died"].first().astype(bool)
    credit = test.groupby("icustayid")["reward_preference"].mean()
    assert (credit[died] < 0).all() and (credit[~died] > 0).all()
