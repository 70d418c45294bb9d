"""The OPE study's verdict on a hand-made long table: the metric table's numbers (Spearman, regret,
coverage, MAE, ESS, criteria) are the table's, and the recommendation's words follow the ranking
(most criteria, then Spearman, then regret; a full tie goes to the first row)."""

import numpy as np
import pandas as pd
import pytest

from pipelines.studies.ope_study import metric_table, recommendation_markdown


def rows(form, estimator, estimates, half_width, ess=None):
    """One row per policy: policy i (of n) has true value i and true mortality (n + 1 - i) / 10, so
    the last is the best."""
    estimates = np.asarray(estimates, dtype=float)
    value = np.arange(1.0, len(estimates) + 1)
    return pd.DataFrame(
        {
            "form": form,
            "estimator": estimator,
            "member": [f"policy {index}" for index in range(len(estimates))],
            "estimate": estimates,
            "low": estimates - half_width,
            "high": estimates + half_width,
            "true_return": value,
            "true_mortality": (len(estimates) + 1 - value) / 10,
            "ess": 10 * value if ess is None else ess,
        }
    )


def verdict(*parts) -> str:
    return "\n".join(recommendation_markdown(metric_table(pd.concat(parts, ignore_index=True))))


def test_metric_table_numbers_are_the_table_s():
    table = pd.concat(
        [
            rows("greedy", "wdr", [1.5, 2.5, 3.5, 4.5], half_width=1.0),  # in order, every interval holds
            rows("greedy", "dm", [4.0, 3.0, 2.0, 1.0], half_width=0.1),  # reversed: deploys the worst
            rows("greedy", "wis", [np.nan, np.nan, 2.0, 1.0], half_width=0.1, ess=(1.0, 2.0, 3.0, 5.0)),
        ],
        ignore_index=True,
    )
    metrics = metric_table(table).set_index("estimator")
    assert metrics.loc["wdr", ["n", "zoo", "intervals", "criteria_met"]].tolist() == [4, 4, 4, 3]
    assert metrics.loc["wdr", "spearman"] == pytest.approx(1.0) and metrics.loc[
        "wdr", "regret"
    ] == pytest.approx(0)
    assert metrics.loc["wdr", "mae"] == pytest.approx(0.5) and metrics.loc["wdr", "coverage"] == 1.0
    assert metrics.loc["wdr", "median_ess"] == 25.0
    assert metrics.loc["dm", "spearman"] == pytest.approx(-1.0)
    assert metrics.loc["dm", "regret"] == pytest.approx(30.0)  # 40% deployed against the best 10%
    assert metrics.loc["dm", "coverage"] == 0.0 and metrics.loc["dm", "criteria_met"] == 0
    assert (
        metrics.loc["wis", ["n", "intervals"]].tolist() == [2, 2] and metrics.loc["wis", "median_ess"] == 2.5
    )
    assert np.isnan(metrics.loc["wis", "spearman"])  # two finite estimates rank nothing


def test_the_most_criteria_win_and_the_words_say_which_were_met():
    text = verdict(
        rows("greedy", "dm", [1.5, 2.5, 3.5, 4.5], half_width=0.1),  # ranks right, covers nothing: 2 criteria
        rows("greedy", "wdr", [1.0, 2.0, 3.0, 4.5], half_width=0.6),  # ranks right and covers: 3 criteria
        rows("greedy", "wdr_lower_bound", [1.0, 2.0, 3.0, 4.0], half_width=0.0),  # not recommendable
    )
    assert text.startswith(
        "Recommended: WDR, greedy: Spearman 1.00 [1.00, 1.00], regret 0.0 points, coverage 100.0%\n\n"
        "All three criteria are met (Spearman >= 0.8, regret <= 1 point, coverage >= 90%)."
    )
    assert (
        "- DM, greedy: Spearman 1.00 [1.00, 1.00], regret 0.0 points, coverage 0.0%, 2 of 3 criteria" in text
    )


def test_equal_criteria_go_to_the_higher_spearman_before_the_lower_regret():
    text = verdict(
        rows(
            "greedy", "dm", [2.5, 3.5, 1.5, 4.5, 5.5], half_width=0.1
        ),  # Spearman 0.7, regret 0: 1 criterion
        rows(
            "greedy", "dr", [1.5, 2.5, 3.5, 5.5, 4.5], half_width=0.1
        ),  # Spearman 0.9, regret 10: 1 criterion
    )
    # five policies: Spearman's interval over resampled policies is wide
    assert text.startswith(
        "Recommended: DR, greedy: Spearman 0.90 [0.11, 1.00], regret 10.0 points, coverage 0.0%"
    )
    assert (
        "Criteria not all met: missed regret <= 1 point (10.0 points), coverage >= 90% (0.0%); met Spearman >= 0.8."
        in text
    )
    assert (
        "- DM, greedy: Spearman 0.70 [-0.67, 1.00], regret 0.0 points, coverage 0.0%, 1 of 3 criteria" in text
    )


def test_a_full_tie_goes_to_the_first_row_and_a_partial_estimator_says_so():
    text = verdict(
        rows("greedy", "dr", [1.5, 2.5, 3.5, 4.5], half_width=0.1),
        rows("greedy", "dm", [1.5, 2.5, 3.5, 4.5], half_width=0.1),  # the same numbers as dr
        rows("greedy", "wis", [np.nan, np.nan, 1.0, 4.0], half_width=2.0),
    )
    assert text.startswith(
        "Recommended: DR, greedy: Spearman 1.00 [1.00, 1.00], regret 0.0 points, coverage 0.0%"
    )
    assert (
        "- DM, greedy: Spearman 1.00 [1.00, 1.00], regret 0.0 points, coverage 0.0%, 2 of 3 criteria" in text
    )
    assert (
        "- WIS, greedy: Spearman n/a, regret 0.0 points, coverage 100.0%, 2 of 3 criteria; scores only 2 of 4 policies"
        in text
    )


def test_a_tie_at_the_precision_shown_is_said_to_be_one():
    tied = verdict(
        rows("greedy", "dm", [1.5, 2.5, 3.5, 4.5], half_width=0.1),
        rows("greedy", "dr", [1.5, 2.5, 3.5, 4.5], half_width=0.1),  # the same numbers as dm
        rows("greedy", "wdr", [2.5, 1.5, 3.5, 4.5], half_width=0.1),  # Spearman 0.8: not tied
    )
    assert tied.splitlines()[2] == (
        "A tie at the precision shown, with DR, greedy (Spearman 1.00 [1.00, 1.00], regret 0.0 points, coverage 0.0%): "
        "as many criteria, the same Spearman and regret. The order picks the first by digits the report does "
        "not show: on these numbers it is a tie."
    )
    apart = verdict(
        rows("greedy", "dm", [1.5, 2.5, 3.5, 4.5], half_width=0.1),
        rows("greedy", "wdr", [2.5, 1.5, 3.5, 4.5], half_width=0.1),
    )
    assert "tie" not in apart


def test_both_worlds_put_each_estimator_beside_its_row_on_the_other_world(tmp_path):
    from pipelines.run.ope_accuracy import write_metrics
    from pipelines.studies.ope_study import both_worlds_markdown

    here = metric_table(
        pd.concat(
            [
                rows("greedy", "wdr", [1.5, 2.5, 3.5, 4.5], half_width=1.0),  # every goal met here
                rows("greedy", "dm", [4.0, 3.0, 2.0, 1.0], half_width=0.1),  # none
            ],
            ignore_index=True,
        )
    )
    there = metric_table(rows("greedy", "wdr", [4.0, 3.0, 2.0, 1.0], half_width=0.1))  # wdr fails there
    write_metrics(tmp_path / "icu", "ICU-Sepsis", there)
    folders = {"the simulator": tmp_path / "sim", "ICU-Sepsis": tmp_path / "icu"}
    text = "\n".join(both_worlds_markdown(here, "the simulator", folders))
    assert "## On the simulator and ICU-Sepsis" in text
    assert "no estimator and form meets them all" in text  # wdr meets all here, none there
    assert "| WDR | greedy | 1.00 / 0.0 / 100.0% (of 4) | -1.00 / 30.0 / 0.0% (of 4) | 3 + 0 of 3 |" in text
    assert "| DM | greedy | -1.00 / 30.0 / 0.0% (of 4) | not measured | 0 + ? of 3 |" in text
    alone = "\n".join(
        both_worlds_markdown(here, "the simulator", {"the simulator": tmp_path, "ICU-Sepsis": tmp_path / "x"})
    )
    assert (
        "Not measured: ICU-Sepsis" in alone
        and "Every goal on the simulator (" in alone
        and "WDR (greedy)." in alone
    )


def test_why_an_estimator_misses_its_goals_comes_from_its_own_errors():
    from pipelines.studies.ope_study import why_missed

    table = pd.concat(
        [
            rows("greedy", "dm", [4.0, 3.0, 2.0, 1.0], half_width=0.1),  # reversed, tight intervals
            rows("greedy", "wdr", [1.5, 2.5, 3.5, 4.5], half_width=1.0),  # meets every goal
        ],
        ignore_index=True,
    )
    metrics = metric_table(table).set_index("estimator", drop=False)
    assert why_missed(table, metrics.loc["wdr"], 100) == []
    spearman, coverage, regret = why_missed(table, metrics.loc["dm"], 100)
    # errors 3, 1, -1, -3 (sd 2.58) against true values 1..4 (sd 1.29); DM has no weights to cite
    assert (
        spearman
        == "Spearman -1.00: its error (sd 2.58 on the return scale) against the spread of the zoo's true values (sd 1.29)"
    )
    assert coverage.startswith(
        "coverage 0.0%: its intervals' median half-width 0.10 against its median absolute error 2.00"
    )
    assert "2 of 4 policies (mean error +0.00)" in coverage
    assert regret.startswith("regret 30.0 points")
