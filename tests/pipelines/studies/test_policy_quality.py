"""The policy-quality report end to end on a tiny simulated run (slow), and its resumability."""

import json

import pandas as pd
import pytest

from pipelines.run.artifacts import RunFolder
from pipelines.studies import policy_quality
from pipelines.studies.policy_quality import PolicyQualityConfig, Variant, build_report

TINY = dict(
    patients=200,
    reward_steps=20,
    algos=["bcq", "bc"],
    rewards=["terminal", "preference"],
    seeds=[0, 1],
    steps=60,
    rollout_patients=40,
    curve_patients=20,
    curves=["bcq-terminal"],
    algo_configs={"bcq": {"checkpoint_every": 30, "log_every": 30}},
    ablations=[
        Variant(
            name="bcq-terminal-free",
            algo="bcq",
            reward="terminal",
            knob="support off",
            algo_config={"support_threshold": 0.0, "checkpoint_every": 30, "log_every": 30},
            ensemble=True,
        )
    ],
)


@pytest.mark.slow
@pytest.mark.long  # the study end to end: about 2 minutes, apart from `make test`
def test_report_has_every_variant_reference_and_checkpoint_and_resumes(tmp_path, monkeypatch):
    config = PolicyQualityConfig(**TINY)
    run, out = RunFolder(tmp_path / "run"), tmp_path / "reports"
    report = build_report(config, run, out, "the command", quiet=True).read_text()
    assert report.splitlines()[2] == "Regenerate: `the command`"
    for name in (
        "bcq-terminal",
        "bcq-preference",
        "bc-terminal",
        "bcq-terminal-free",
        "physician",
        "observation rule",
        "oracle",
        "bcq-terminal-free-ensemble",
    ):
        assert name in report
    assert {
        "policy_quality_mortality.png",
        "policy_quality_diagnostics.png",
        "policy_quality_training.png",
    } <= {path.name for path in (out / "figures").iterdir()}
    seeds = pd.read_csv(run.root / "quality" / "seeds.csv")
    assert len(seeds) == 4 * 2 + 1 and seeds["mortality"].between(0, 1).all()
    assert (seeds["mortality_low"] <= seeds["mortality"]).all() and (
        seeds["mortality"] <= seeds["mortality_high"]
    ).all()
    policies = seeds[seeds["seed"] >= 0]  # every seed has a WDR in its interval; the ensemble has none
    assert (policies["wdr_low"] <= policies["wdr"]).all() and (policies["wdr"] <= policies["wdr_high"]).all()
    assert seeds.loc[seeds["seed"] < 0, "wdr"].isna().all()
    curve = json.loads((run.root / "quality" / "bcq-terminal.json").read_text())["results"]["curve"]
    assert sorted({row["step"] for row in curve}) == [30, 60]

    def no_training(*args, **kwargs):
        raise AssertionError("a finished variant was trained again")

    monkeypatch.setattr(policy_quality, "run_train_policy", no_training)
    assert build_report(config, run, out, "the command", quiet=True).read_text() == report
    # the committed tables alone rebuild it (no run folder read)
    monkeypatch.setattr(policy_quality, "prepare_run", no_training)
    assert policy_quality.render_from_data(out, "the command").read_text() == report


@pytest.mark.long
def test_on_icu_sepsis_truths_are_exact_or_sampled_for_a_history_policy(tmp_path):
    pytest.importorskip("icu_sepsis")
    from sepsis_rl.cohort.icu_sepsis import load_icu_sepsis, reference_policies, true_outcome

    config = PolicyQualityConfig(
        source="icu-sepsis",
        patients=200,
        algos=["tabular-q", "tql-history"],
        rewards=["hand"],
        seeds=[0, 1],
        rollout_patients=300,
        algo_configs={"tabular-q": {"n_clusters": 10}, "tql-history": {"n_clusters": 10}},
    )
    run, out = RunFolder(tmp_path / "run"), tmp_path / "reports"
    report = build_report(config, run, out, "the command", quiet=True).read_text()
    assert not (run.reward / "preference").exists()  # no variant learns from it
    assert report.startswith("# Policy quality on ICU-Sepsis")
    mdp = load_icu_sepsis()
    rewards = mdp.outcome_rewards(15.0)
    optimal = true_outcome(mdp, reference_policies(mdp, rewards, 0.99)["optimal"], rewards, 0.99)
    assert f"optimal {100 * optimal.mortality:.1f}% (survival {optimal.survival:.3f})" in report
    seeds = pd.read_csv(run.root / "quality" / "seeds.csv").set_index("variant")
    exact, sampled = seeds.loc["tabular-q-hand"], seeds.loc["tql-history-hand"]
    assert exact["truth_patients"].isna().all() and (exact["mortality_low"] == exact["mortality_high"]).all()
    assert (sampled["truth_patients"] == 300).all() and (
        sampled["mortality_low"] < sampled["mortality_high"]
    ).all()
    assert (
        seeds["mortality"] >= optimal.mortality - 0.05
    ).all()  # none far below the optimum (sampled: noise)
