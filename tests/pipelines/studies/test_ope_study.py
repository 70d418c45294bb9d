"""The OPE study's metrics on hand-made cases, and the study end to end on a tiny run (slow)."""

import re

import numpy as np
import pandas as pd
import pytest

from pipelines.run.artifacts import RunFolder
from pipelines.stages.preprocess import PreprocessConfig, run_preprocess
from pipelines.stages.train_policy import TrainPolicyConfig, run_train_policy
from pipelines.studies import ope_study
from pipelines.studies.ope_study import (
    FormSetting,
    OPEStudyConfig,
    coverage,
    metric_table,
    recommendation,
    regret_points,
    run_study,
    spearman,
)
from sepsis_rl.evaluation.fqe import FQEConfig


def test_spearman_is_the_rank_correlation_and_ignores_missing_estimates():
    truths = np.array([1.0, 2.0, 3.0, 4.0])
    assert spearman(np.array([10.0, 20.0, 30.0, 40.0]) ** 3, truths) == pytest.approx(1.0)
    assert spearman(np.array([4.0, 3.0, 2.0, 1.0]), truths) == pytest.approx(-1.0)
    # one swap of four: 1 - 6 * 2 / (4 * 15)
    assert spearman(np.array([1.0, 3.0, 2.0, 4.0]), truths) == pytest.approx(0.8)
    # ties take their average rank: ranks (1.5, 1.5, 3, 4) against (1, 2, 3, 4)
    assert spearman(np.array([1.0, 1.0, 3.0, 4.0]), truths) == pytest.approx(
        np.corrcoef([1.5, 1.5, 3, 4], truths)[0, 1]
    )
    assert spearman(np.array([np.nan, 2.0, 3.0, 4.0]), truths) == pytest.approx(1.0)
    assert np.isnan(spearman(np.array([np.nan, np.nan, 3.0, 4.0]), truths))


def test_regret_is_the_picked_policys_mortality_above_the_best_in_points():
    mortality = np.array([0.15, 0.12, 0.20])
    assert regret_points(np.array([9.0, 10.0, 1.0]), mortality) == pytest.approx(0.0)
    assert regret_points(np.array([11.0, 10.0, 1.0]), mortality) == pytest.approx(3.0)
    # the best policy has no estimate: it cannot be picked, but it still sets the best mortality
    assert regret_points(np.array([1.0, np.nan, 2.0]), mortality) == pytest.approx(8.0)
    assert np.isnan(regret_points(np.full(3, np.nan), mortality))


def test_coverage_counts_intervals_that_hold_the_truth():
    truths = np.array([1.0, 2.0, 3.0, 4.0])
    low, high = np.array([0.0, 2.5, 2.0, np.nan]), np.array([2.0, 3.0, 3.0, np.nan])
    assert coverage(low, high, truths) == pytest.approx(2 / 3)  # the undefined interval is left out
    assert coverage(np.array([0.0, 3.0]), np.array([np.inf, np.inf]), truths[:2]) == pytest.approx(0.5)
    assert np.isnan(coverage(np.full(2, np.nan), np.full(2, np.nan), truths[:2]))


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
        "wdr", ["spearman", "regret", "mae", "coverage", "goals_met"]
    ].tolist() == pytest.approx([1.0, 0.0, 0.2, 1.0, 3])
    assert metrics.loc["wis", ["spearman", "regret", "coverage", "goals_met"]].tolist() == pytest.approx(
        [-1.0, 8.0, 0.0, 0]
    )
    assert metrics.loc["dm", "n"] == 3 and metrics.loc["dm", "goals_met"] == 3
    best = recommendation(metric_table(table))
    assert (best["estimator"], best["form"]) == (
        "wdr",
        "greedy",
    )  # dm meets the goals too but misses a policy


@pytest.mark.slow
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
        r"Recommended: [^,]+, (greedy|mixture \(eps = 0\.5\)): Spearman -?\d\.\d\d, "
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
    monkeypatch.setattr(ope_study, "rollout", recomputed)
    monkeypatch.setattr(ope_study.RunFQE, "model_terms", recomputed)
    assert run_study(config, run, out, "the command", quiet=True).read_text() == report
