"""`sepsis-rl demo` end to end with a tiny config: every stage runs and the report has ground truth."""

import json

import pytest
from typer.testing import CliRunner

from cli.main import app
from pipelines.studies.demo import DEMO_CONFIG, QUICK_CONFIG, DemoConfig
from sepsis_rl.config import build_config

TINY = """
rewards = ["preference", "hand"]
[preprocess]
patients = 400
[fit_reward]
steps = 60
eval_every = 30
[train_policy]
seeds = [0, 1]
steps = 300
[evaluate]
name = "demo"
ground_truth = true
ground_truth_patients = 200
bootstrap = 200
[evaluate.fqe]
n_iterations = 18
steps_per_iteration = 20
hidden = 16
"""


def test_shipped_demo_configs_are_valid():
    for path in (DEMO_CONFIG, QUICK_CONFIG):
        config = build_config(DemoConfig, path)
        assert config.train_policy.algo == "d3qn-ec" and config.evaluate.ground_truth
        assert config.rewards == ["preference", "hand"]


@pytest.mark.slow
@pytest.mark.long  # every stage end to end: about 25 s, apart from `make test`
def test_demo_runs_every_stage_and_reports_ground_truth(tmp_path):
    config_file = tmp_path / "tiny.toml"
    config_file.write_text(TINY)
    run = tmp_path / "run"
    result = CliRunner().invoke(
        app, ["demo", "--run", str(run), "--config", str(config_file), "--quiet", "--device", "cpu"]
    )
    assert result.exit_code == 0, result.output
    report_path = run / "eval" / "demo" / "report.md"
    assert result.output.strip().splitlines()[-1] == f"report: {report_path}"
    report = json.loads((run / "eval" / "demo" / "report.json").read_text())
    rows = {row["policy"]: row for row in report["rows"]}
    assert list(rows) == ["physician", "d3qn-ec-preference", "d3qn-ec-hand"]
    assert rows["d3qn-ec-preference"]["seeds"] == 2
    for row in rows.values():
        assert 0 <= row["true_mortality"] <= 1
    # the physician's observed test return and its simulated ground truth agree within noise
    assert abs(rows["physician"]["value"] - rows["physician"]["true_return"]) < 3.0
    stages = [entry["stage"] for entry in json.loads((run / "manifest.json").read_text())["stages"]]
    assert stages == ["preprocess", "fit-reward", "relabel", "train-policy", "train-policy", "evaluate"]
