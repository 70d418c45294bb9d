"""The headline estimator's measured accuracy, read from the OPE study's tables of each world: the
matching row's numbers in one sentence, and "not measured" where a world has no table or row."""

import pandas as pd

from pipelines.run.ope_accuracy import measured, trust_line, write_metrics

METRICS = pd.DataFrame(
    [
        {"form": "mixture (eps = 0.5)", "estimator": "wdr_refit", "n": 49, "zoo": 49, "spearman": 0.4,
         "regret": 1.6, "coverage": 1.0, "intervals": 10, "criteria_met": 1},
        {"form": "greedy", "estimator": "wdr_refit", "n": 49, "zoo": 49, "spearman": 0.9,
         "regret": 0.0, "coverage": 0.95, "intervals": 49, "criteria_met": 3},
    ]
)  # fmt: skip


def test_the_matching_row_of_each_world_or_not_measured(tmp_path):
    write_metrics(tmp_path / "sim", "the simulator", METRICS)
    folders = {"the simulator": tmp_path / "sim", "ICU-Sepsis": tmp_path / "icu"}  # icu: no table
    accuracy = measured("wdr_refit", "mixture (eps = 0.5)", folders)
    assert accuracy["ICU-Sepsis"] is None
    assert (
        accuracy["the simulator"]["spearman"] == 0.4 and accuracy["the simulator"]["world"] == "the simulator"
    )
    assert measured("dm", "mixture (eps = 0.5)", folders)["the simulator"] is None  # no such row
    line = trust_line("WDR + FQE refits", "mixture (eps = 0.5)", accuracy)
    assert line.startswith("WDR + FQE refits of the mixture (eps = 0.5) form against a known truth")
    assert (
        "on the simulator Spearman 0.40, regret 1.6 points, coverage 100% (of 10) over 49 policies: missed Spearman, "
        "regret; on ICU-Sepsis not measured." in line
    )


def test_every_goal_met_is_said_so(tmp_path):
    write_metrics(tmp_path, "the simulator", METRICS)
    accuracy = measured("wdr_refit", "greedy", {"the simulator": tmp_path})
    assert "over 49 policies: every goal met." in trust_line("WDR + FQE refits", "greedy", accuracy)
