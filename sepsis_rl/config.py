"""Typed configuration objects: pydantic models that reject unknown keys.

Every stage and algorithm has one config model. Values come from, in increasing priority, the
model's defaults, a TOML file (`--config FILE.toml`) and the command-line flags.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, TypeVar

import pydantic

from sepsis_rl.errors import UserInputError


class StrictConfig(pydantic.BaseModel):
    """Base of every config: unknown keys are an error, values are validated on assignment."""

    model_config = pydantic.ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


ConfigT = TypeVar("ConfigT", bound=StrictConfig)


def read_toml(path: Path | str, what: str = "config") -> dict[str, Any]:
    """Read a TOML file into a dict, turning every failure into a one-line UserInputError."""
    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"{what} file {path}: not found")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise UserInputError(f"{what} file {path}: not valid TOML ({error})") from None


def format_validation_error(error: pydantic.ValidationError, source: str | None) -> str:
    """One line naming each offending key: `config.toml: steps: Input should be > 0` for a file,
    `--steps: Input should be > 0` for flags alone (flags are the keys with dashes)."""
    parts = []
    for issue in error.errors():
        key = ".".join(str(part) for part in issue["loc"]) or "<root>"
        flag = "--" + str(issue["loc"][0]).replace("_", "-") if issue["loc"] else key
        if issue["type"] == "extra_forbidden":
            parts.append(f"{key}: unknown key")
        elif issue["type"] == "missing":
            parts.append(f"{flag}: required (a flag, or `{key}` in the config file)")
        else:
            parts.append(f"{key if source else flag}: {issue['msg']}")
    return (f"{source}: " if source else "") + "; ".join(parts)


def build_config(
    model: type[ConfigT],
    config_file: Path | str | None = None,
    section: str | None = None,
    **overrides: Any,
) -> ConfigT:
    """Defaults < TOML file (optionally one `[section]` of it) < flags that were given (not None)."""
    values: dict[str, Any] = {}
    source = None
    if config_file is not None:
        values = read_toml(config_file)
        source = str(config_file)
        if section is not None and section in values and isinstance(values[section], dict):
            values = values[section]
    values.update({key: value for key, value in overrides.items() if value is not None})
    try:
        return model.model_validate(values)
    except pydantic.ValidationError as error:
        raise UserInputError(format_validation_error(error, source)) from None
