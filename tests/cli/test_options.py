"""Commands generated from config models: help, defaults and choices come from the field, the
value goes back into it, and a core ParameterError is shown under the flag that sets it."""

from typing import Literal

import pydantic
from typer import Typer
from typer.testing import CliRunner

from cli.options import Flag, stage_command
from sepsis_rl.config import StrictConfig
from sepsis_rl.errors import ParameterError


class Inner(StrictConfig):
    k: int = pydantic.Field(3, gt=0, description="Neighbours.")


class Example(StrictConfig):
    algo: Literal["a", "b"] = pydantic.Field("a", description="The learner.")
    steps: int = pydantic.Field(10, gt=0, description="Gradient steps.")
    gamma: float = pydantic.Field(0.9, description="Discount.")
    verbose: bool = pydantic.Field(False, description="Say more.")
    inner: Inner = Inner()
    seed: int = 0


# What each example command runs, set by the test: stage_command takes the stage by name
# ("module:function", imported when the command runs), so the names below call these.
STAGES = {}


def run_example(config, run, quiet):
    return STAGES["example"](config, run, quiet)


def run_other_stage(config, run, quiet):
    return STAGES["other_stage"](config, run, quiet)


def _app(pipeline):
    STAGES["example"] = pipeline
    command = stage_command(
        Example,
        f"{__name__}:run_example",
        section="example",
        flags=["algo", "steps", "gamma", "verbose", Flag("inner.k", name="--inner-k")],
        doc="An example stage.",
    )
    app = Typer()
    app.command("example")(command)
    app.command("other")(lambda: None)  # two commands, so typer keeps the subcommand name
    return app


def test_help_reads_the_fields_description_default_and_choices():
    result = CliRunner().invoke(_app(lambda config, run, quiet: {}), ["example", "--help"])
    assert result.exit_code == 0
    for text in (
        "The learner.",
        "(a, b)",
        "Gradient steps.",
        "Neighbours.",
        "--inner-k",
        "--no-verbose",
        "--seed",
    ):
        assert text in result.output, text


def test_flags_show_no_value_placeholder():
    """`--verbose/--no-verbose` and `--quiet` take no value, so their help shows no `<bool>`; a flag
    that takes one still shows its type."""
    result = CliRunner().invoke(
        _app(lambda config, run, quiet: {}), ["example", "--help"], env={"COLUMNS": "100"}
    )
    lines = {line.split()[1]: line for line in result.output.splitlines() if line.startswith("│ --")}
    assert "<bool>" not in lines["--verbose"] and "<bool>" not in lines["--quiet"]
    assert "<int>" in lines["--steps"]


def test_flags_file_and_defaults_reach_the_config(tmp_path):
    seen = {}

    def pipeline(config, run, quiet):
        seen.update(config=config, run=run.root, quiet=quiet)
        return {"done": 1}

    config_file = tmp_path / "c.toml"
    config_file.write_text("[example]\ngamma = 0.5\nsteps = 4\n")
    result = CliRunner().invoke(
        _app(pipeline),
        [
            "example",
            "--steps",
            "7",
            "--inner-k",
            "5",
            "--verbose",
            "--config",
            str(config_file),
            "--run",
            str(tmp_path),
        ],
    )
    assert result.exit_code == 0, result.output
    config = seen["config"]
    assert (config.algo, config.steps, config.gamma, config.verbose, config.inner.k) == ("a", 7, 0.5, True, 5)
    assert seen["run"] == tmp_path and "done: 1" in result.output


def test_a_bad_value_and_a_core_parameter_error_name_the_flag(tmp_path):
    app = _app(lambda config, run, quiet: {})
    bad = CliRunner().invoke(app, ["example", "--inner-k", "0", "--run", str(tmp_path)])
    assert bad.exit_code == 2 and "--inner-k: Input should be greater than 0" in bad.output

    def pipeline(config, run, quiet):
        raise ParameterError("gamma", "must be in (0, 1)", ("inner.k", "too many"))

    failed = CliRunner().invoke(_app(pipeline), ["example", "--run", str(tmp_path)])
    assert failed.exit_code == 2
    assert "error: --gamma: must be in (0, 1); --inner-k: too many" in failed.output
    assert "Traceback" not in failed.output


def test_a_choice_outside_the_literal_is_refused_by_name(tmp_path):
    result = CliRunner().invoke(_app(lambda config, run, quiet: {}), ["example", "--algo", "z"])
    assert result.exit_code == 2 and "--algo" in result.output


def test_one_config_file_serves_several_commands(tmp_path):
    """A file with `[example]` and `[other_stage]` tables: each command reads its own."""
    seen = {}
    STAGES["other_stage"] = lambda config, run, quiet: seen.update(k=config.k) or {}
    other = stage_command(
        Inner,
        f"{__name__}:run_other_stage",
        section="other_stage",
        flags=[],
        doc="x",
    )
    config_file = tmp_path / "c.toml"
    config_file.write_text("[example]\nsteps = 4\n[other_stage]\nk = 9\n")
    app = _app(lambda config, run, quiet: seen.update(steps=config.steps) or {})
    app.command("other-stage")(other)
    for command in ("example", "other-stage"):
        result = CliRunner().invoke(
            app, [command, "--config", str(config_file), "--run", str(tmp_path / "r")]
        )
        assert result.exit_code == 0, result.output
    assert seen == {"steps": 4, "k": 9}
    # a file without the command's table: the other commands' tables are theirs, not unknown keys
    only_other = tmp_path / "o.toml"
    only_other.write_text("[other_stage]\nk = 2\n")
    result = CliRunner().invoke(app, ["example", "--config", str(only_other), "--run", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
