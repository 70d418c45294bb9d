"""The simulator report's sections on hand-made tables: the numbers are the table's (Table 3's
groups, the mortality summary, the reference policies' rows and their difference to the physician)."""

from types import SimpleNamespace

import pandas as pd

from pipelines.studies.simulator_report import (
    _policy_section,
    _table_3_section,
    correlation_findings,
    delayed_credit_findings,
    interval_comparison,
    policy_findings,
    withheld_start_findings,
)

STAYS = pd.DataFrame(
    {
        "died": [0, 0, 1, 1],
        "died_90d": [0, 1, 1, 1],
        "hours": [8, 12, 20, 72],  # 2, 3, 5 and 18 four-hour steps
        "age": [50.0, 70.0, 60.0, 80.0],
        "female": [1, 0, 1, 1],
        "weight": [70.0, 80.0, 90.0, 60.0],
        "readmission": [0, 0, 0, 1],
        "elixhauser": [1, 2, 3, 6],
        "mechvent": [0, 1, 1, 1],
    }
)


def line(text: str, start: str) -> str:
    (found,) = [row for row in text.splitlines() if row.startswith(start)]
    return found


def test_table_3_shows_each_group_s_means_and_counts():
    text = _table_3_section(STAYS)
    assert line(text, "| survivors | simulated") == "| survivors | simulated | 50.0 | 60.0 | 10.0 | 2 |"
    assert (
        line(text, "| non-survivors | simulated") == "| non-survivors | simulated | 100.0 | 70.0 | 46.0 | 2 |"
    )
    assert line(text, "| survivors | paper") == "| survivors | paper | 43.6 | 63.2 | 57.6 | 15,583 |"
    assert line(text, "In-hospital mortality") == (
        "In-hospital mortality: simulated 50.00% (paper 12.93%); 90-day 75.00%. Weight 75.0 kg, readmission "
        "25.0%, Elixhauser 3.00, ventilated at some point 75.0%. Stay length: 2-18 steps (mean 7.00); "
        "75.0% end before 72 h by death or discharge."
    )


def result(mortality, low, high, mortality_90d, mean_return):
    return SimpleNamespace(
        mortality=mortality, mortality_ci=(low, high), mortality_90d=mortality_90d, mean_return=mean_return
    )


def test_the_policy_rows_are_the_rollouts_numbers_against_the_physician(tmp_path):
    results = {
        "physician": result(0.12, 0.11, 0.13, 0.15, 10.5),
        "no-treatment": result(0.4, 0.38, 0.42, 0.45, -3.25),
        "oracle": result(0.05, 0.045, 0.055, 0.06, 13.0),
    }
    text = _policy_section(results, STAYS, tmp_path)
    assert (
        line(text, "| physician |") == "| physician | 12.00% | 11.00-13.00% | 15.00% | 10.50 | +0.00 points |"
    )
    assert line(text, "| no-treatment |") == (
        "| no-treatment | 40.00% | 38.00-42.00% | 45.00% | -3.25 | +28.00 points |"
    )
    assert line(text, "| oracle |") == "| oracle | 5.00% | 4.50-5.50% | 6.00% | 13.00 | -7.00 points |"
    assert (
        "Observed mortality of the cohort: 50.00%; the physician in closed loop on new patients: 12.00% (-38.00 points"
        in text
    )
    assert (tmp_path / "simulator_policies.png").is_file()


def test_intervals_apart_say_below_or_above_and_overlapping_ones_inconclusive():
    assert interval_comparison((0.09, 0.10), (0.11, 0.13)) == "below"
    assert interval_comparison((0.14, 0.15), (0.11, 0.13)) == "above"
    assert interval_comparison((0.10, 0.11), (0.11, 0.13)) == "inconclusive"  # they share 0.11
    assert interval_comparison((0.05, 0.20), (0.11, 0.13)) == "inconclusive"


def test_the_policy_sentences_follow_the_intervals():
    physician = result(0.12, 0.11, 0.13, 0.15, 10.5)
    beaten = {
        "physician": physician,
        "observation rule": result(0.10, 0.09, 0.105, 0.12, 10.6),
        "oracle": result(0.07, 0.065, 0.075, 0.09, 11.0),
    }
    text = policy_findings(beaten, observed=0.125)
    assert "inside the physician's 95% interval: the cohort is that same loop" in text
    assert "below the physician's (95% intervals apart): the physician is beatable" in text
    assert "The oracle's is below the observation rule's" in text
    overlapping = {**beaten, "observation rule": result(0.115, 0.105, 0.125, 0.13, 10.5)}
    text = policy_findings(overlapping, observed=0.14)
    assert "outside the physician's 95% interval" in text
    assert "The observation rule against the physician is inconclusive (their 95% intervals overlap)." in text
    assert "beatable" not in text and "The oracle's is below" in text
    assert "observation rule" not in policy_findings({"physician": physician}, observed=0.12)


def test_the_correlation_sentence_compares_the_two():
    assert correlation_findings(0.5, -0.6).startswith("The summed shaping rises with survival, less closely")
    assert correlation_findings(-0.7, 0.6).startswith("The summed shaping falls with survival, more closely")


def test_the_delayed_credit_sentences_follow_the_group_means():
    rest = {"map_0": 72.0, "map_20": 71.0, "creatinine_0": 1.3, "creatinine_20": 1.3, "creatinine_44": 1.2}
    shock = {"map_0": 56.0, "map_20": 63.0, "creatinine_0": 1.5, "creatinine_20": 1.6, "creatinine_44": 1.8}
    assert delayed_credit_findings({**shock, "mortality": 25.0}, {**rest, "mortality": 4.0}) == (
        "The early-shock group's MAP gap to the rest narrows from 16.0 to 8.0 mmHg by hour 20; its "
        "creatinine keeps rising to hours 44-47; and it dies more often than the rest."
    )
    flat = {**shock, "map_20": 50.0, "creatinine_44": 1.55, "mortality": 3.0}
    assert delayed_credit_findings(flat, {**rest, "mortality": 4.0}) == (
        "The early-shock group's MAP gap to the rest does not narrow by hour 20 (16.0, then 21.0 mmHg); "
        "its creatinine does not keep rising to hours 44-47; and it dies no more often than the rest."
    )


def test_the_withheld_start_sentence_is_inconclusive_where_the_intervals_overlap():
    overlapping = withheld_start_findings((5.2, 1.0), (0.104, 0.122), (0.092, 0.109))
    assert overlapping.startswith("The MAP gap narrows from 5.2 mmHg at hour 8 to 1.0 at hour 24; whether")
    assert "inconclusive here" in overlapping and "credit for it" not in overlapping
    apart = withheld_start_findings((5.2, 6.0), (0.13, 0.15), (0.09, 0.11))
    assert apart.startswith("The MAP gap does not narrow from hour 8 (5.2 mmHg) to hour 24 (6.0)")
    assert "above mortality treated (95% intervals apart)" in apart and "credit for it" in apart
