"""The simulator report's sections on hand-made tables: the numbers are the table's (Table 3's
groups, the mortality summary, the reference policies' rows and their difference to the physician)."""

from types import SimpleNamespace

import pandas as pd

from pipelines.studies.simulator_report import _policy_section, _table_3_section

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
