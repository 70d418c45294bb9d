"""A policy knows the data it learnt from: evaluate, recommend and simulate refuse (exit 2, one line
naming both runs) a policy of another run, of data preprocessed again since, of another run's
`--data` table, or one without a record; a copied run keeps its policies."""

import json
import shutil

import pytest
from typer.testing import CliRunner

from cli.main import app
from pipelines.run.artifacts import RunFolder
from pipelines.run.provenance import data_record
from tests.features.cohort_fixture import hourly_cohort

TRAIN = ["--algo", "d3qn", "--reward", "terminal", "--steps", "10", "--compile", "off", "--quiet"]


def invoke(*arguments):
    return CliRunner().invoke(app, [str(argument) for argument in arguments])


def preprocess(run: RunFolder, cohort, *extra):
    result = invoke("preprocess", "--input", cohort, "--run", run.root, "--quiet", *extra)
    assert result.exit_code == 0, result.output


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Runs `a` (a trained policy) and `b`, preprocessed from different cohorts, and new patients."""
    folder = tmp_path_factory.mktemp("provenance")
    for name, seed in (("a", 0), ("b", 1)):
        hourly_cohort(30, seed=seed).to_csv(folder / f"{name}.csv", index=False)
    a, b = RunFolder(folder / "a"), RunFolder(folder / "b")
    preprocess(a, folder / "a.csv")
    preprocess(b, folder / "b.csv")
    result = invoke("train-policy", "--run", a.root, *TRAIN)
    assert result.exit_code == 0, result.output
    patients = folder / "new.csv"
    hourly_cohort(4, seed=9).drop(columns=["died_in_hosp", "mortality_90d"]).to_csv(patients, index=False)
    return folder, a, b, patients


def recommend(run: RunFolder, policy, patients, out):
    return invoke(
        "recommend", "--run", run.root, "--policy", policy, "--input", patients, "--out", out, "--quiet"
    )


def assert_refused(result, *named):
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1
    for text in named:
        assert str(text) in result.output, result.output


def test_a_policy_records_the_fingerprint_of_its_runs_data(runs):
    _, a, b, _ = runs
    config = json.loads((a.policies / "d3qn-terminal-s0" / "config.json").read_text())
    assert config["trained_on"] == data_record(a)
    assert data_record(a)["data_fingerprint"] != data_record(b)["data_fingerprint"]


def test_a_policy_of_another_run_is_refused_naming_both(runs, tmp_path):
    _, a, b, patients = runs
    policy = a.policies / "d3qn-terminal-s0"
    refusals = [
        recommend(b, policy, patients, tmp_path / "r.csv"),
        invoke("evaluate", "--run", b.root, "--policy", policy, "--quiet"),
        invoke("simulate", "--run", b.root, "--policy", policy, "--patients", "2", "--quiet"),
    ]
    for result in refusals:
        assert_refused(
            result, f"data of run {a.root} (data ", f"that of run {b.root} (data ", f"use --run {a.root}"
        )
    assert not (tmp_path / "r.csv").exists()
    assert recommend(a, policy, patients, tmp_path / "r.csv").exit_code == 0


def test_a_copied_run_keeps_its_policies(runs, tmp_path):
    _, a, _, patients = runs
    copy = RunFolder(tmp_path / "copy")
    shutil.copytree(a.root, copy.root)
    result = recommend(copy, copy.policies / "d3qn-terminal-s0", patients, tmp_path / "r.csv")
    assert result.exit_code == 0, result.output


def test_a_policy_trained_before_the_data_was_preprocessed_again_is_refused(runs, tmp_path):
    folder, _, _, patients = runs
    run = RunFolder(tmp_path / "again")
    preprocess(run, folder / "a.csv")
    assert invoke("train-policy", "--run", run.root, *TRAIN).exit_code == 0
    preprocess(run, folder / "b.csv", "--force")
    result = recommend(run, run.policies / "d3qn-terminal-s0", patients, tmp_path / "r.csv")
    assert_refused(result, "before it was preprocessed again", "sepsis-rl train-policy")


def test_training_on_another_runs_table_records_that_run(runs, tmp_path):
    _, a, b, patients = runs
    run = RunFolder(tmp_path / "c")
    shutil.copytree(a.root, run.root)
    result = invoke("train-policy", "--run", run.root, "--data", b.split("train"), "--name", "from-b", *TRAIN)
    assert result.exit_code == 0, result.output
    assert f"warning: --data {b.split('train')}: a table of run {b.root}" in result.output
    policy = run.policies / "from-b-s0"
    assert_refused(recommend(run, policy, patients, tmp_path / "r.csv"), b.root, run.root)
    assert recommend(b, policy, patients, tmp_path / "r.csv").exit_code == 0


def test_a_policy_without_a_record_is_refused(runs, tmp_path):
    _, a, _, patients = runs
    policy = tmp_path / "old-s0"
    shutil.copytree(a.policies / "d3qn-terminal-s0", policy)
    description = json.loads((policy / "config.json").read_text())
    del description["trained_on"]  # as written before policies recorded their data
    (policy / "config.json").write_text(json.dumps(description))
    assert_refused(recommend(a, policy, patients, tmp_path / "r.csv"), "records no fingerprint", "retrain")


def test_the_run_a_policy_came_from_is_suggested_only_while_it_holds_that_data(runs, tmp_path):
    folder, a, b, patients = runs
    origin = RunFolder(tmp_path / "origin")
    shutil.copytree(a.root, origin.root)
    assert invoke("train-policy", "--run", origin.root, "--name", "here", *TRAIN).exit_code == 0
    preprocess(origin, folder / "b.csv", "--force")
    result = recommend(b, origin.policies / "here-s0", patients, tmp_path / "r.csv")
    assert_refused(
        result,
        f"data of run {origin.root} (data ",
        f"retrain it with `sepsis-rl train-policy --run {b.root}`",
    )
    assert "use --run" not in result.output
