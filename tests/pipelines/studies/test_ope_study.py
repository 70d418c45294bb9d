"""The OPE study's metric table on a hand-made zoo, and the study end to end on a tiny run (slow)."""

import re

import numpy as np
import pandas as pd
import pytest

from pipelines.run.artifacts import RunFolder
from pipelines.stages.config import PreprocessConfig, TrainPolicyConfig
from pipelines.stages.preprocess import run_preprocess
from pipelines.stages.train_policy import run_train_policy
from pipelines.studies import ope_study, worlds
from pipelines.studies.ope_study import (
    FormSetting,
    OPEStudyConfig,
    metric_table,
    recommendation,
    run_study,
)
from sepsis_rl.errors import ParameterError
from sepsis_rl.evaluation.config import FQEConfig


def _rows(form, estimator, estimates, truths, mortality, half_width):
    return [
        {
            "member": f"p{index}",
            "kind": "policy",
            "form": form,
            "estimator": estimator,
            "estimate": estimate,
            "low": estimate - half_width,
            "high": estimate + half_width,
            "ess": 100.0,
            "true_return": truth,
            "true_mortality": dead,
        }
        for index, (estimate, truth, dead) in enumerate(zip(estimates, truths, mortality))
    ]


def test_metric_table_and_recommendation_on_a_hand_made_zoo():
    truths, mortality = [5.0, 6.0, 7.0, 8.0], [0.20, 0.18, 0.15, 0.12]
    table = pd.DataFrame(
        _rows("greedy", "wis", [8.0, 7.0, 6.0, 5.0], truths, mortality, 0.1)
        + _rows("greedy", "wdr", [5.2, 6.2, 7.2, 8.2], truths, mortality, 0.5)
        + _rows("greedy", "dm", [5.0, 6.0, np.nan, 8.0], truths, mortality, 0.5)
    )
    metrics = metric_table(table).set_index("estimator")
    assert metrics.loc[
        "wdr", ["spearman", "regret", "mae", "coverage", "criteria_met"]
    ].tolist() == pytest.approx([1.0, 0.0, 0.2, 1.0, 3])
    assert metrics.loc["wis", ["spearman", "regret", "coverage", "criteria_met"]].tolist() == pytest.approx(
        [-1.0, 8.0, 0.0, 0]
    )
    assert metrics.loc["dm", "n"] == 3 and metrics.loc["dm", "criteria_met"] == 3
    best = recommendation(metric_table(table))
    assert (best["estimator"], best["form"]) == (
        "wdr",
        "greedy",
    )  # dm meets the criteria too but misses a policy


@pytest.mark.slow
@pytest.mark.long
def test_study_end_to_end_on_a_tiny_run_and_resumes(tmp_path, monkeypatch):
    run, out = RunFolder(tmp_path / "run"), tmp_path / "reports"
    run_preprocess(PreprocessConfig(patients=150), run, quiet=True)
    for algo in ("bcq", "bc"):
        run_train_policy(
            TrainPolicyConfig(
                algo=algo,
                reward="terminal",
                steps=40,
                device="cpu",
                keep_checkpoints=algo == "bcq",
                algo_config={"checkpoint_every": 20, "log_every": 20},
            ),
            run,
            quiet=True,
        )
    config = OPEStudyConfig(
        policies=["*-s0", "*-s0/checkpoints/step-20"],
        forms=[FormSetting(), FormSetting(name="mixture", fqe_refits=2)],
        rollout_patients=30,
        bootstrap=20,
        fqe=FQEConfig(n_iterations=20, steps_per_iteration=5),
    )
    assert run_study(config, run, out, "the command", quiet=True, only="bc-*") is None
    assert not (out / "ope.md").exists()
    report = run_study(config, run, out, "the command", quiet=True).read_text()
    lines = report.splitlines()
    assert lines[2] == "Regenerate: `the command`"
    assert re.fullmatch(
        r"Recommended: [^,]+, (greedy|mixture \(eps = 0\.5\)): Spearman -?\d\.\d\d( \[-?\d\.\d\d, -?\d\.\d\d\])?, "
        r"regret -?\d+\.\d points, coverage (\d+\.\d%|n/a)",
        lines[4],
    )
    for name in (
        "bcq-terminal-s0",
        "bcq-terminal-s0-step-20",
        "bc-terminal-s0",
        "physician-knn",
        "observation-rule",
        "paper protocol",
        "WDR lower bound",
        "| mixture (eps = 0.5) | DM + FQE refits | 5/5 |",
    ):
        assert name in report
    assert "| greedy | DM + FQE refits |" not in report  # no refits in that form
    names = {path.name for path in (run.root / "ope_study").glob("*.json")}
    assert len(names) == 5 * 2 + 5 and "physician-knn--mixture-eps0.5.json" in names
    assert "physician-knn--mixture-eps0.5--refits.json" in names
    assert {"ope_greedy.png", "ope_mixture-eps0.5.png"} <= {path.name for path in (out / "figures").iterdir()}

    def recomputed(*args, **kwargs):
        raise AssertionError("an unchanged (policy, form) was computed again")

    monkeypatch.setattr(ope_study, "evaluate_policy", recomputed)
    monkeypatch.setattr(worlds, "rollout", recomputed)
    monkeypatch.setattr(ope_study.RunFQE, "model_terms", recomputed)
    assert run_study(config, run, out, "the command", quiet=True).read_text() == report
    # the committed tables alone rebuild it (no run folder read)
    monkeypatch.setattr(ope_study, "load_context", recomputed)
    assert ope_study.render_from_data(out, "the command").read_text() == report


@pytest.mark.long
def test_on_icu_sepsis_the_truth_is_the_mdp_s_and_the_simulator_s_reference_is_refused(tmp_path):
    pytest.importorskip("icu_sepsis")
    from sepsis_rl.cohort.icu_sepsis import load_icu_sepsis, state_policy, true_outcome
    from sepsis_rl.evaluation.forms import PolicyForm
    from sepsis_rl.policy.registry import load_policy

    run, out = RunFolder(tmp_path / "run"), tmp_path / "reports"
    run_preprocess(PreprocessConfig(source="icu-sepsis", patients=200), run, quiet=True)
    for algo in ("tabular-q", "tql-history"):
        run_train_policy(
            TrainPolicyConfig(algo=algo, reward="terminal", algo_config={"n_clusters": 10}), run, quiet=True
        )
    config = OPEStudyConfig(
        references=["physician"],
        forms=[FormSetting(), FormSetting(name="mixture")],
        rollout_patients=300,
        bootstrap=20,
        fqe=FQEConfig(n_iterations=4, steps_per_iteration=5),
    )
    with pytest.raises(ParameterError, match="references"):
        run_study(config.model_copy(update={"references": ["physician", "observation-rule"]}), run, out, "c")
    report = run_study(config, run, out, "the command", quiet=True).read_text()
    assert report.startswith("# Off-policy evaluation against the truth on ICU-Sepsis")
    table = pd.read_csv(run.root / "ope_study" / "estimates.csv")
    greedy = table[(table["form"] == "greedy") & (table["estimator"] == "wdr")].set_index("member")
    mdp = load_icu_sepsis()
    policy = load_policy(run.policies / "tabular-q-terminal-s0")
    per_state = state_policy(mdp, lambda s: PolicyForm("greedy").probabilities(policy, s), 0.0, 1, 0)
    exact = true_outcome(mdp, per_state, mdp.outcome_rewards(15.0), 0.99)
    assert greedy.loc["tabular-q-terminal-s0", "true_return"] == pytest.approx(exact.mean_return)
    assert greedy.loc["tabular-q-terminal-s0", "true_return_se"] == 0  # exact
    assert greedy.loc["tql-history-terminal-s0", "true_return_se"] > 0  # history: sampled on 300 stays
