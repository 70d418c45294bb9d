"""`sepsis-rl cohort` and `sepsis-rl simulate`: files, the JSON line, one-line errors with exit 2."""

import json

import numpy as np
import pandas as pd
from typer.testing import CliRunner

from cli.main import app
from sepsis_rl.cohort.schema import HOURLY_COLUMNS, MIMICTABLE_COLUMNS
from sepsis_rl.data.schema import OUTCOME_COLUMNS

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(arg) for arg in args])


def test_cohort_writes_csv_parquet_and_mimictable(tmp_path):
    run = tmp_path / "run"
    result = invoke(
        "cohort", "--patients", 40, "--seed", 2, "--out", tmp_path / "c.csv", "--run", run, "--quiet"
    )
    assert result.exit_code == 0, result.output
    csv = pd.read_csv(tmp_path / "c.csv")
    assert list(csv.columns) == [*HOURLY_COLUMNS, *OUTCOME_COLUMNS] and csv["icustayid"].nunique() == 40
    invoke("cohort", "--patients", 40, "--seed", 2, "--out", tmp_path / "c.parquet", "--run", run, "--quiet")
    assert len(pd.read_parquet(tmp_path / "c.parquet")) == len(csv)
    result = invoke(
        "cohort",
        "--patients",
        40,
        "--seed",
        2,
        "--out",
        tmp_path / "m.parquet",
        "--format",
        "mimictable",
        "--run",
        run,
        "--quiet",
    )
    assert result.exit_code == 0, result.output
    table = pd.read_parquet(tmp_path / "m.parquet")
    assert list(table.columns) == [*MIMICTABLE_COLUMNS, *OUTCOME_COLUMNS]
    assert table.groupby("icustayid")["bloc"].min().eq(1).all() and table["bloc"].max() <= 18
    hours = csv.groupby("icustayid").size()
    assert (table.groupby("icustayid").size() == (hours + 3) // 4).all()
    # bloc k of a stay: the means, fluid sum and vasopressor maximum of its hours 4(k-1) .. 4k-1
    csv["bloc"] = csv.groupby("icustayid").cumcount() // 4 + 1
    expected = csv.groupby(["icustayid", "bloc"]).agg(
        MeanBP=("MeanBP", "mean"),
        input_4hourly=("input_hourly", "sum"),
        max_dose_vaso=("max_dose_vaso", "max"),
        start=("charttime", "first"),
    )
    got = table.set_index(["icustayid", "bloc"]).loc[expected.index]
    assert np.allclose(got["MeanBP"], expected["MeanBP"], atol=1e-3, equal_nan=True)
    assert np.allclose(got["input_4hourly"], expected["input_4hourly"], atol=1e-2)
    assert np.allclose(got["max_dose_vaso"], expected["max_dose_vaso"], atol=1e-4)
    epoch_seconds = (pd.to_datetime(expected["start"]) - pd.Timestamp(0)).dt.total_seconds()
    assert (got["charttime"].to_numpy() == epoch_seconds.to_numpy()).all()
    assert json.loads((run / "manifest.json").read_text())["stages"][0]["stage"] == "cohort"


def test_simulate_prints_one_json_line(tmp_path):
    result = invoke(
        "simulate", "--policy", "no-treatment", "--patients", 50, "--seed", 1, "--run", tmp_path, "--quiet"
    )
    assert result.exit_code == 0, result.output
    line = result.output.strip()
    assert "\n" not in line
    summary = json.loads(line)
    assert summary["policy"] == "no-treatment" and summary["n_patients"] == 50
    assert summary["mortality_ci"][0] <= summary["mortality"] <= summary["mortality_ci"][1]
    assert -15 <= summary["mean_return"] <= 15


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    cases = [
        ("simulate", "--policy", "clinician", "--run", tmp_path),
        ("simulate", "--patients", 0, "--run", tmp_path),
        ("simulate", "--seed", -3, "--run", tmp_path),
        ("simulate", "--policy", tmp_path, "--run", tmp_path),  # a folder that is no policy
        ("cohort", "--patients", -1, "--run", tmp_path),
        ("cohort", "--out", tmp_path / "cohort.txt", "--run", tmp_path),
        ("cohort", "--format", "wide", "--run", tmp_path),
    ]
    for case in cases:
        result = invoke(*case, "--quiet")
        assert result.exit_code == 2, (case, result.output)
        assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1, (
            result.output
        )


def test_simulate_a_policy_folder_needs_the_runs_transform(tmp_path, monkeypatch):
    import sepsis_rl.policy.registry

    folder = tmp_path / "policies" / "bc-terminal-s0"
    folder.mkdir(parents=True)
    monkeypatch.setattr(sepsis_rl.policy.registry, "load_policy", lambda path, device="cpu": object())
    result = invoke("simulate", "--policy", folder, "--run", tmp_path, "--quiet")
    assert result.exit_code == 2 and "transform.json" in result.output and "preprocess" in result.output


def test_simulate_a_policy_folder_with_the_runs_transform(tmp_path, monkeypatch):
    import sepsis_rl.policy.registry
    from pipelines.run.artifacts import RunFolder, write_json
    from pipelines.run.provenance import data_record
    from sepsis_rl.cohort.simulator import generate_cohort
    from sepsis_rl.features.aggregation import aggregate_to_steps
    from sepsis_rl.features.transform import CohortTransform, TransformConfig

    steps = aggregate_to_steps(generate_cohort(200, 0))
    transform = CohortTransform.fit(steps, steps["icustayid"].unique(), TransformConfig())
    write_json(tmp_path / "data" / "transform.json", transform.to_dict())
    folder = tmp_path / "policies" / "stand-in"
    # the record of the run's data that train-policy writes: simulate refuses a policy without it
    write_json(folder / "config.json", {"trained_on": data_record(RunFolder(tmp_path))})

    class FluidsForEveryone:
        n_actions = 25

        def q_values(self, states):
            return None

        def action_probabilities(self, states, temperature=1.0):
            return np.eye(25)[self.greedy_action(states)]

        def greedy_action(self, states):
            assert states.shape[1] == len(transform.state_columns)
            return np.full(len(states), 15, dtype=np.int64)

    monkeypatch.setattr(
        sepsis_rl.policy.registry, "load_policy", lambda path, device="cpu": FluidsForEveryone()
    )
    result = invoke("simulate", "--policy", folder, "--patients", 60, "--run", tmp_path, "--quiet")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["policy"] == str(folder) and 0 <= summary["mortality"] <= 1
