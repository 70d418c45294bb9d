"""preprocess --source icu-sepsis -> train-policy -> evaluate --ground-truth on a tiny run: the
stages run unchanged on the logged stays, and the truth is the MDP's, exact."""

import json

import numpy as np
import pytest

from pipelines.run.artifacts import RunFolder
from pipelines.stages.config import EvaluateConfig, PreprocessConfig, TrainPolicyConfig
from pipelines.stages.evaluate import run_evaluate
from pipelines.stages.preprocess import run_preprocess
from pipelines.stages.train_policy import run_train_policy
from sepsis_rl.errors import UserInputError
from sepsis_rl.evaluation.forms import PolicyForm
from sepsis_rl.policy.registry import load_policy

pytest.importorskip("icu_sepsis")

from sepsis_rl.cohort.icu_sepsis import (  # noqa: E402
    OBSERVATION_DRAWS,
    load_icu_sepsis,
    state_policy,
    true_outcome,
)

NOISE = 0.0  # the noisy observations' average is tests/cohort/test_icu_sepsis.py's


@pytest.mark.slow
def test_preprocess_train_and_evaluate_with_the_exact_truth(tmp_path):
    run = RunFolder(tmp_path / "run")
    run_preprocess(
        PreprocessConfig(source="icu-sepsis", patients=300, observation_noise=NOISE), run, quiet=True
    )
    assert not run.transform.exists()  # the centres are the state: nothing is fitted
    report = json.loads((run.data / "report.json").read_text())
    assert report["input"] == "icu-sepsis" and report["stays_kept"] == 300
    algo_config = {"n_clusters": 20}
    run_train_policy(
        TrainPolicyConfig(algo="tabular-q", reward="terminal", algo_config=algo_config), run, quiet=True
    )
    config = EvaluateConfig(
        policies=["tabular-q-*"], ground_truth=True, wdr=False, bootstrap=10, policy_form="softmax"
    )
    run_evaluate(config, run, quiet=True)
    report = json.loads((run.eval / "default" / "report.json").read_text())
    physician, policy = report["rows"]
    references = report["physician_model"]["references"]

    mdp = load_icu_sepsis()
    rewards = mdp.outcome_rewards(15.0)
    expert = true_outcome(mdp, mdp.physician, rewards, 0.99)
    assert physician["true_mortality"] == pytest.approx(expert.mortality, abs=1e-12)
    assert references["physician"]["true_mortality"] == physician["true_mortality"]
    greedy = state_policy(
        mdp,
        lambda states: PolicyForm("greedy").probabilities(
            load_policy(run.policies / "tabular-q-terminal-s0"), states
        ),
        NOISE,
        OBSERVATION_DRAWS,
        config.seed,
    )
    assert policy["greedy_true_mortality"] == pytest.approx(
        true_outcome(mdp, greedy, rewards, 0.99).mortality
    )
    assert policy["greedy_true_mortality_ci"] == [policy["greedy_true_mortality"]] * 2  # exact, no sampling
    for row in (physician, policy):  # no policy beats the optimal one on the evaluation reward
        for key in ("true_return", "greedy_true_return"):
            assert row[key] <= references["optimal"]["true_return"] + 1e-9
    assert references["optimal"]["true_mortality"] < 0.14 < references["random"]["true_mortality"]
    assert (
        np.isfinite(policy["true_mortality"]) and policy["true_mortality"] != policy["greedy_true_mortality"]
    )
    markdown = (run.eval / "default" / "report.md").read_text()
    assert "dynamic programming" in markdown
    # how far to trust the headline: its accuracy where the truth was known (ope_accuracy.py's tables)
    assert report["trust"]["estimator"] == "WIS" and set(report["trust"]["worlds"]) == {
        "the simulator",
        "ICU-Sepsis",
    }
    assert "**How far to trust it.** WIS of the softmax (T = 1) form against a known truth" in markdown


def test_icu_sepsis_takes_no_input_file(tmp_path):
    with pytest.raises(UserInputError, match="--input"):
        run_preprocess(
            PreprocessConfig(source="icu-sepsis", input=tmp_path / "cohort.csv"), RunFolder(tmp_path / "run")
        )
    with pytest.raises(UserInputError, match="--observation-noise"):
        run_preprocess(PreprocessConfig(observation_noise=0.1), RunFolder(tmp_path / "run"))


@pytest.mark.slow
def test_a_policy_with_history_gets_its_truth_sampled_on_the_mdp(tmp_path):
    run = RunFolder(tmp_path / "run")
    run_preprocess(PreprocessConfig(source="icu-sepsis", patients=150), run, quiet=True)
    run_train_policy(
        TrainPolicyConfig(algo="d3qn-h", reward="terminal", steps=20, algo_config={"compile": "off"}),
        run,
        quiet=True,
    )
    config = EvaluateConfig(
        policies=["d3qn-h-*"], ground_truth=True, ground_truth_patients=500, wdr=False, bootstrap=10
    )
    run_evaluate(config, run, quiet=True)
    physician, policy = json.loads((run.eval / "default" / "report.json").read_text())["rows"]
    assert physician["true_mortality_ci"] == [physician["true_mortality"]] * 2  # exact
    low, high = policy["greedy_true_mortality_ci"]
    assert low < policy["greedy_true_mortality"] < high and high - low < 0.1  # sampled on 500 stays
    # the mixture form's truth reads the KNN physician on s_t of the history input
    assert policy["true_mortality"] != policy["greedy_true_mortality"]
    assert "a policy with history" in (run.eval / "default" / "report.md").read_text()
