"""`sepsis-rl study ...`: each study's flags reach it, its report names the command that
regenerates it, and bad input is one line with exit 2."""

from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app as main_app
from cli.study import app
from pipelines.studies import ope_study, policy_quality


def test_simulator_writes_its_report_with_the_command_that_regenerates_it(tmp_path):
    flags = ["--patients", "40", "--rollout-patients", "10", "--seed", "3"]
    result = CliRunner().invoke(app, ["simulator", *flags, "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    report = (tmp_path / "simulator.md").read_text()
    assert f"Regenerate: `sepsis-rl study simulator {' '.join(flags)}`" in report
    assert "Cohort: 40 stays, seed 3" in report and "Policies: 10 new patients, seed 4" in report


def test_a_bad_flag_value_or_config_file_is_one_line_and_exit_2(tmp_path):
    result = CliRunner().invoke(app, ["simulator", "--patients", "0", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "--patients" in result.output and "Traceback" not in result.output
    missing = tmp_path / "missing.toml"
    for study in ("policy-quality", "ope"):
        result = CliRunner().invoke(app, [study, "--config", str(missing), "--run", str(tmp_path)])
        assert result.exit_code == 2 and f"{missing}: not found" in result.output, study


def test_the_toml_studies_get_their_config_run_and_regenerate_command(tmp_path, monkeypatch):
    calls = {}

    def recorded(name):
        def study(config, run, out, command, quiet, only, data_command=None):
            calls[name] = (config, run.root, out, command, quiet, only, data_command)
            return None if only else out / f"{name}.md"

        return study

    monkeypatch.setattr(policy_quality, "build_report", recorded("policy_quality"))
    monkeypatch.setattr(ope_study, "run_study", recorded("ope"))
    config = tmp_path / "study.toml"
    config.write_text("rollout_patients = 7\n")
    common = ["--config", str(config), "--run", str(tmp_path / "run"), "--out", str(tmp_path)]
    result = CliRunner().invoke(app, ["policy-quality", *common, "--only", "bcq-*", "--quiet"])
    assert result.exit_code == 0, result.output
    settings, run, out, command, quiet, only, data_command = calls["policy_quality"]
    assert settings.rollout_patients == 7 and (run, out, quiet, only) == (
        tmp_path / "run",
        tmp_path,
        True,
        "bcq-*",
    )
    # the report is headed by the command that rebuilds it from its committed tables
    assert command == f"sepsis-rl study policy-quality --from-table --out {tmp_path}"
    assert data_command == f"sepsis-rl study policy-quality {' '.join(common)}"
    assert "computed: the variants matching bcq-*" in result.output
    result = CliRunner().invoke(app, ["ope", *common])
    assert result.exit_code == 0, result.output
    settings, run, out, command, quiet, only, data_command = calls["ope"]
    assert settings.rollout_patients == 7 and (quiet, only) == (False, None)
    assert command == f"sepsis-rl study ope --from-table --out {tmp_path}"
    assert data_command == f"sepsis-rl study ope {' '.join(common)}"
    assert f"written: {tmp_path / 'ope.md'}" in result.output


def test_policy_quality_help_shows_its_default_config_run_and_out():
    result = CliRunner().invoke(app, ["policy-quality", "--help"])
    assert result.exit_code == 0
    assert "--install-completion" not in CliRunner().invoke(main_app, ["study", "--help"]).output
    for default in (
        Path("pipelines/configs/policy_quality.toml"),
        Path("runs/policy-quality"),
        Path("reports"),
    ):
        assert str(default) in result.output


@pytest.mark.parametrize("study", ["policy-quality", "ope", "paper-preset"])
def test_from_table_without_the_committed_tables_is_one_line_exit_2(study, tmp_path):
    result = CliRunner().invoke(app, [study, "--from-table", "--out", str(tmp_path)])
    assert (
        result.exit_code == 2 and "missing (make it with the study's run: drop --from-table)" in result.output
    )
    assert "Traceback" not in result.output
