"""Determinism across stages (same seed, same machine, eager: the same bytes from preprocess to
evaluate) and test-split isolation (no test stay influences anything fitted)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipelines.run.artifacts import RunFolder
from pipelines.stages.cohort import run_cohort
from pipelines.stages.config import (
    CohortConfig,
    EvaluateConfig,
    FitRewardConfig,
    PreprocessConfig,
    RelabelConfig,
    TrainPolicyConfig,
)
from pipelines.stages.evaluate import run_evaluate
from pipelines.stages.fit_reward import run_fit_reward
from pipelines.stages.preprocess import run_preprocess
from pipelines.stages.relabel import run_relabel
from pipelines.stages.train_policy import run_train_policy
from tests.hardening.harness import run_files

REWARD = FitRewardConfig(steps=100, eval_every=50, embed_dim=16, feedforward_dim=32, n_layers=1, device="cpu")
POLICY = TrainPolicyConfig(
    algo="d3qn", reward="preference", steps=200, seeds=[0], compile="off", device="cpu",
    algo_config={"hidden": 32, "checkpoint_every": 100},
)  # fmt: skip
EVALUATE = EvaluateConfig.model_validate(
    {
        "policies": ["d3qn-preference-*"],
        "name": "tiny",
        "bootstrap": 20,
        "fqe_refits": 0,
        "device": "cpu",
        "fqe": {"n_iterations": 4, "steps_per_iteration": 10, "batch_size": 128},
    }
)


def downstream(run: RunFolder) -> None:
    """fit-reward, relabel, train-policy and evaluate on a preprocessed run, tiny."""
    for stage, config in (
        (run_fit_reward, REWARD),
        (run_relabel, RelabelConfig()),
        (run_train_policy, POLICY),
        (run_evaluate, EVALUATE),
    ):
        stage(config, run, quiet=True)


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    path = tmp_path_factory.mktemp("cohort") / "cohort.csv"
    run_cohort(CohortConfig(patients=80, out=path), RunFolder(path.parent / "cohort-run"), quiet=True)
    return path


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:fit-reward")
def test_same_seed_gives_the_same_bytes_from_preprocess_to_evaluate(cohort, tmp_path):
    runs = [RunFolder(tmp_path / name) for name in ("same-seed-one", "same-seed-two")]
    for run in runs:
        run_preprocess(PreprocessConfig(input=cohort), run, quiet=True)
        downstream(run)
    first, second = (run_files(run.root) for run in runs)
    assert any(path.startswith("eval/tiny/") for path in first)
    assert first == second


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:fit-reward")
def test_test_split_rows_change_nothing_fitted(cohort, tmp_path):
    """Change every test stay's measurements and doses in the input (not its outcome: the split is
    stratified by outcome, so that would move stays between splits): the transform, the
    train/val tables, the reward model, the train/val rewards, the policy weights and the
    physician model's train-side counts stay byte-identical."""
    original, changed = RunFolder(tmp_path / "original"), RunFolder(tmp_path / "changed")
    run_preprocess(PreprocessConfig(input=cohort), original, quiet=True)
    test_stays = pd.read_parquet(original.split("test"))["icustayid"].unique()
    frame = pd.read_csv(cohort)
    in_test = frame["icustayid"].isin(test_stays).to_numpy()
    frame.loc[in_test, ["HR", "MeanBP"]] *= 1.3
    frame.loc[in_test, "input_hourly"] = np.where(frame.loc[in_test, "input_hourly"] > 0, 0.0, 250.0)
    changed_cohort = tmp_path / "changed.csv"
    frame.to_csv(changed_cohort, index=False)
    run_preprocess(PreprocessConfig(input=changed_cohort), changed, quiet=True)
    assert not pd.read_parquet(original.split("test")).equals(pd.read_parquet(changed.split("test")))
    for run in (original, changed):
        downstream(run)
    fitted = {
        path: digest
        for path, digest in run_files(original.root).items()
        if path.startswith(("reward/", "policies/"))
        or path in ("data/transform.json", "data/train.parquet", "data/val.parquet")
        or path in ("data/relabelled/train.parquet", "data/relabelled/val.parquet")
    }
    assert "data/transform.json" in fitted and any(path.endswith("model.pt") for path in fitted)
    assert any(path.endswith("weights.pt") for path in fitted)
    changed_files = run_files(changed.root)
    assert {path: changed_files.get(path) for path in fitted} == fitted
