"""The policy-quality report's markdown (`render`) on a hand-made seeds table: its numbers are the
table's means and ranges, and the findings' words follow them, ties included."""

import json

import pandas as pd

from pipelines.run.artifacts import RunFolder
from pipelines.studies.policy_quality import PolicyQualityConfig, ReportContext, Variant, render
from pipelines.studies.worlds import IcuSepsisWorld, SimulatorWorld

CONFIG = PolicyQualityConfig(
    algos=["d3qn-ec", "cql"],
    rewards=["preference", "hand"],
    seeds=[0, 1, 2],
    ablations=[Variant(name="d3qn-ec-preference-mu0", algo="d3qn-ec", reward="preference", knob="mu = 0")],
)
SIMULATOR = SimulatorWorld(None, CONFIG.rollout_patients, CONFIG.rollout_seed)  # no rollout in a report
REFERENCES = {
    "physician": {"mortality": 0.15, "mortality_ci": [0.13, 0.17]},
    "no-treatment": {"mortality": 0.4, "mortality_ci": [0.37, 0.43]},
}


# variant -> (algo, reward, knob)
VARIANTS = {
    "d3qn-ec-preference": ("d3qn-ec", "preference", "default"),
    "d3qn-ec-hand": ("d3qn-ec", "hand", "default"),
    "cql-preference": ("cql", "preference", "default"),
    "cql-hand": ("cql", "hand", "default"),
    "d3qn-ec-preference-mu0": ("d3qn-ec", "preference", "mu = 0"),
}
DIAGNOSTICS = {"unsupported_share": 0.1, "physician_probability": 0.5, "mean_greedy_q": 5.0}
DIAGNOSTICS |= {
    "mean_logged_q": 4.0,
    "mean_return": 3.0,
    "overestimation": 2.0,
    "action_tv": 0.5,
    "agreement": 0.5,
}


def seeds_table(mortality: dict[str, tuple[float, float]]) -> pd.DataFrame:
    """Three seeds per variant with the given true mortality, the same diagnostics for all, and WDR
    4, 6, 8 on seeds 0, 1, 2."""
    return pd.DataFrame(
        [
            {"variant": name, "algo": algo, "reward": reward, "knob": knob, "seed": seed, "mortality": value}
            | DIAGNOSTICS
            | {"wdr": 4.0 + 2 * seed}
            for name, (algo, reward, knob) in VARIANTS.items()
            for seed, value in enumerate(mortality[name])
        ]
    )


def context(run, references=REFERENCES, world=SIMULATOR):
    return ReportContext.of(CONFIG, run, world, references, 3.5)


def report(tmp_path, mortality):
    return render(CONFIG, seeds_table(mortality), pd.DataFrame(), context(RunFolder(tmp_path)), "CMD")


def line(text: str, start: str) -> str:
    (found,) = [row for row in text.splitlines() if row.startswith(start)]
    return found


MORTALITY = {
    "d3qn-ec-preference": (0.09, 0.10, 0.11),  # 10%: 5 points below the physician, apart
    "d3qn-ec-hand": (0.09, 0.10, 0.11),  # a tie with ours
    "cql-preference": (0.15, 0.15, 0.15),  # level with the physician: not below it
    "cql-hand": (0.18, 0.20, 0.22),  # 5 points above, but the interval holds zero
    "d3qn-ec-preference-mu0": (0.12, 0.13, 0.14),  # 3 points above ours on every seed
}
# mu0 - ours = 0.03 on each seed: no spread over seeds, so the interval is the patients' alone,
# 0.03 +- t(2) 4.303 * sqrt((0.13 * 0.87 + 0.10 * 0.90) / 4000) = 0.03 +- 0.0307: [-0.1, +6.1] points


def test_the_tables_show_the_seeds_means_and_ranges(tmp_path):
    text = report(tmp_path, MORTALITY)
    assert line(text, "| d3qn-ec |") == "| d3qn-ec | **10.0%** (9.0%-11.0%) | **10.0%** (9.0%-11.0%) |"
    assert line(text, "| cql |") == "| cql | 15.0% (15.0%-15.0%) | 20.0% (18.0%-22.0%) |"
    assert line(text, "| d3qn-ec-preference-mu0 |") == (
        "| d3qn-ec-preference-mu0 | mu = 0 | 10.0% | 13.0% | +3.0 points [-0.1, +6.1] | 12.0%-14.0% | 10.0% "
        "| 0.50 | 2.0 |"
    )
    assert (
        "References on the same patients: physician 15.0% [13.0%, 17.0%], no-treatment 40.0% [37.0%, 43.0%]."
        in text
    )
    assert line(text, "| cql-hand |").endswith("| 6.0 (4.0 to 8.0) |")  # WDR: the seeds' mean and range
    assert "against the physicians' realised 3.5 there" in text


def test_results_stored_without_wdr_leave_its_cells_empty(tmp_path):
    text = render(
        CONFIG,
        seeds_table(MORTALITY).drop(columns="wdr"),
        pd.DataFrame(),
        context(RunFolder(tmp_path)),
        "CMD",
    )
    assert line(text, "| cql-hand |").endswith("| 0.50 |  |")


def test_the_findings_say_below_or_above_only_where_the_interval_is_apart(tmp_path):
    text = report(tmp_path, MORTALITY)
    # ours and d3qn-ec-hand: -5 points, t(2) 4.303 * sqrt(0.01^2 / 3 + (0.1 * 0.9 + 0.15 * 0.85) / 4000)
    # = 4.0 points either side: apart; cql-hand's +5 +- 6.2 and cql-preference's 0 are not
    assert line(text, "- Below the physicians'") == (
        "- Below the physicians' 15.0%: 2 of 4 default variants (d3qn-ec-preference, d3qn-ec-hand); above: 0; "
        "inconclusive: 2."
    )
    assert line(text, "- Lowest means") == (
        "- Lowest means (not a ranking where the intervals overlap): d3qn-ec-preference 10.0%, d3qn-ec-hand "
        "10.0%, d3qn-ec-preference-mu0 13.0%."
    )
    assert (
        line(text, "- Reward `hand`:")
        == "- Reward `hand`: mean over algorithms 15.0%, lowest d3qn-ec-hand 10.0%."
    )
    assert line(text, "- mu = 0") == (
        "- mu = 0 (d3qn-ec-preference-mu0 against d3qn-ec-preference): +3.0 points [-0.1, +6.1], inconclusive; "
        "unsupported share 10.0% -> 10.0%."
    )


def test_one_seed_gives_a_difference_without_an_interval_and_no_verdict(tmp_path):
    seeds = seeds_table(MORTALITY)
    seeds = seeds[(seeds["variant"] != "d3qn-ec-preference-mu0") | (seeds["seed"] == 0)]
    text = render(CONFIG, seeds, pd.DataFrame(), context(RunFolder(tmp_path)), "CMD")
    assert line(text, "- mu = 0").startswith(
        "- mu = 0 (d3qn-ec-preference-mu0 against d3qn-ec-preference): +3.0 points (1 seed: no interval), "
        "inconclusive;"
    )


ICU_REFERENCES = {  # exact: each interval is the point
    "physician": {"mortality": 0.219, "mortality_ci": [0.219, 0.219]},
    "random": {"mortality": 0.22, "mortality_ci": [0.22, 0.22]},
    "optimal": {"mortality": 0.12, "mortality_ci": [0.12, 0.12]},
}


def test_on_icu_sepsis_exact_truths_add_no_binomial_part_and_the_goal_is_judged(tmp_path):
    mortality = MORTALITY | {
        "d3qn-ec-preference": (0.16, 0.17, 0.18),  # survival 0.83 on average: the 0.82 goal met
        "d3qn-ec-hand": (0.20, 0.21, 0.22),  # 4 points above ours on every seed
        "cql-hand": (0.20, 0.20, 0.20),  # no spread over seeds: only its patients' noise can hide 21.9%
    }
    seeds = seeds_table(mortality).assign(truth_patients=None)
    sampled = seeds["variant"] == "cql-hand"  # a policy with history: its truth sampled on 4,000 stays
    seeds.loc[sampled, "truth_patients"] = 4000
    world = IcuSepsisWorld(0.0, 15.0, 4000, 1)  # the package's MDP is not loaded for a report
    text = render(CONFIG, seeds, pd.DataFrame(), context(RunFolder(tmp_path), ICU_REFERENCES, world), "CMD")
    assert text.startswith("# Policy quality on ICU-Sepsis: true mortality and why")
    assert "References: physician 21.9% (survival 0.781), random 22.0% (survival 0.780)" in text
    assert line(text, "- Goal: d3qn-ec on the preference reward") == (
        "- Goal: d3qn-ec on the preference reward survives 0.82 or more: 0.830 (seeds 0.840, 0.830, 0.820), met."
    )
    # -4 points on every seed, both exact: no spread and no binomial part, so the interval is the point
    assert line(text, "- Goal: no worse than on the hand reward") == (
        "- Goal: no worse than on the hand reward: d3qn-ec-preference minus d3qn-ec-hand in mortality "
        "-4.0 points [-4.0, -4.0], better (lower mortality)."
    )
    # against the physicians' exact 21.9%: cql-preference's 15% on every seed is -6.9 +- 0 points;
    # d3qn-ec-hand's 21% +- t(2) 4.303 * 0.01 / sqrt(3) = 2.5 points holds it, and so does cql-hand's
    # sampled 20% +- t(2) 4.303 * sqrt((0.2 * 0.8 + 0.219 * 0.781) / 4000) = 3.9 points (exact, it would not)
    assert line(text, "- Below the physicians'") == (
        "- Below the physicians' 21.9%: 2 of 4 default variants (d3qn-ec-preference, cql-preference); above: 0; "
        "inconclusive: 2."
    )


def test_a_reward_model_no_better_than_the_majority_label_is_said_so(tmp_path):
    run = RunFolder(tmp_path)
    (run.reward / "preference").mkdir(parents=True)
    metrics = {"val_log_loss": 0.629, "majority_log_loss": 0.523, "val_auc": 0.63}
    (run.reward / "preference" / "metrics.json").write_text(json.dumps(metrics))
    text = render(CONFIG, seeds_table(MORTALITY), pd.DataFrame(), context(run), "CMD")
    assert line(text, "- Reward model `preference`") == (
        "- Reward model `preference` on val: log-loss 0.629 against the majority label's 0.523, AUC 0.63: it does "
        "**not** beat the majority baseline, so the reward relabelled from it rests on little more than R_ep."
    )
    assert "Reward model" not in report(tmp_path / "none", MORTALITY)  # no model fitted: no line


def test_the_committed_tables_alone_rebuild_the_report(tmp_path):
    """build_report's OUT/data/ (seeds, context) -> render_from_data: the same report, headed by the
    command that rebuilds it and naming the one that made the tables."""
    from dataclasses import asdict

    from pipelines.run.artifacts import write_json, write_table
    from pipelines.studies.policy_quality import CONTEXT_FILE, SEEDS_TABLE, render_from_data

    seeds = seeds_table(MORTALITY)
    made = ReportContext.of(
        CONFIG, RunFolder(tmp_path / "run"), SIMULATOR, REFERENCES, 3.5, "sepsis-rl study LONG"
    )
    write_table(tmp_path / "data" / SEEDS_TABLE, seeds)
    write_json(tmp_path / "data" / CONTEXT_FILE, {"config": CONFIG.model_dump(mode="json"), **asdict(made)})
    rebuilt = render_from_data(tmp_path, "sepsis-rl study policy-quality --from-table").read_text()
    assert rebuilt == render(
        CONFIG, seeds, pd.DataFrame(), made, "sepsis-rl study policy-quality --from-table"
    )
    assert rebuilt.splitlines()[2:5] == [
        "Regenerate: `sepsis-rl study policy-quality --from-table`",
        "",
        "Its results tables, in [data/](data/), come from `sepsis-rl study LONG` (a long run).",
    ]
    assert (tmp_path / "figures" / "policy_quality_mortality.png").is_file()
