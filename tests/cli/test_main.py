from typer.testing import CliRunner

from cli.main import COMMANDS as LISTED_COMMANDS
from cli.main import app

COMMANDS = [
    "preprocess",
    "fit-reward",
    "relabel",
    "train-policy",
    "evaluate",
    "maze",
    "demo",
    "cohort",
    "simulate",
    "recommend",
]


def test_every_command_has_help():
    runner = CliRunner()
    for command in COMMANDS:
        result = runner.invoke(app, [command, "--help"])
        assert result.exit_code == 0, command
        assert "--run" in result.output, command


def test_bad_config_file_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("definitely_not_a_key = 1\n")
    result = CliRunner().invoke(app, ["fit-reward", "--config", str(bad), "--run", str(tmp_path)])
    assert result.exit_code == 2
    assert "Traceback" not in result.output


def test_help_shows_flags_without_a_value_placeholder():
    """A flag takes no value, so no help shows `<bool>` beside it, typer's own --help included."""
    runner = CliRunner()
    for arguments in [[], *([name] for name in LISTED_COMMANDS), ["experiment", "run"]]:
        result = runner.invoke(app, [*arguments, "--help"], env={"COLUMNS": "100"})
        assert result.exit_code == 0, arguments
        assert "--help" in result.output and "<bool>" not in result.output, arguments
