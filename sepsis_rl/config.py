"""Typed configuration objects: pydantic models that reject unknown keys.

Every stage and algorithm has one config model. Values come from, in increasing priority, the
model's defaults, a TOML file (`--config FILE.toml`) and the command-line flags.
"""

from __future__ import annotations

import tomllib
from collections.abc import Collection
from pathlib import Path
from typing import Annotated, Any, TypeVar

import pydantic

from sepsis_rl.errors import ParameterError, UserInputError


class StrictConfig(pydantic.BaseModel):
    """Base of every config: unknown keys are an error, values are validated on assignment."""

    model_config = pydantic.ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


ConfigT = TypeVar("ConfigT", bound=StrictConfig)

# Keys renamed so that one quantity has one spelling everywhere (the KNN k is `n_neighbors`, a
# k-means cluster count `n_clusters`): a config file or saved policy with an old key is told its new one.
RENAMED_KEYS = {"n_neighbours": "n_neighbors", "support_clusters": "n_clusters"}


def comma_list(value: Any) -> Any:
    """`a,b,c` from the command line or TOML as a list; a single number is a list of one; lists pass."""
    if isinstance(value, str):
        return [part.strip() for part in value.split(",") if part.strip()]
    if isinstance(value, int):
        return [value]
    return value


def check_discount(gamma: float) -> float:
    """gamma in (0, 1), the one bound of every discount (learners, estimators, rollouts). 1 is left
    out: with it the Bellman backup is no contraction, and a learner bootstrapping through a cycle
    (a k-means cluster that leads back to itself, a maze episode cut at its time limit) diverges on
    positive rewards."""
    if not 0 < gamma < 1:
        raise ParameterError("gamma", f"must be in (0, 1), got {gamma}")
    return gamma


# A discount as a config field: check_discount's bound.
Discount = Annotated[float, pydantic.AfterValidator(check_discount)]


def seed_list(value: Any) -> Any:
    """`comma_list`, refusing an item that is not a whole number (`0-9` is no range syntax here)."""
    items = comma_list(value)
    for item in items if isinstance(items, list) else []:
        if isinstance(item, str) and not item.lstrip("-").isdigit():
            raise ParameterError(
                "seeds", f"{item!r} is not a seed; give whole numbers >= 0 separated by commas, e.g. 0,1,2"
            )
    return items


# Seeds, one run each: a list, or `0,1,2` as the command line gives it (the one parser of seeds).
Seeds = Annotated[list[pydantic.NonNegativeInt], pydantic.BeforeValidator(seed_list)]


def read_toml(path: Path | str, what: str = "config") -> dict[str, Any]:
    """Read a TOML file into a dict, turning every failure into a one-line UserInputError."""
    path = Path(path)
    if path.is_dir():
        raise UserInputError(f"{what} file {path}: is a directory, not a file")
    if not path.is_file():
        raise UserInputError(f"{what} file {path}: not found")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise UserInputError(f"{what} file {path}: not valid TOML ({error})") from None


def format_validation_error(error: pydantic.ValidationError, source: str | None) -> UserInputError:
    """The error naming each offending key: `config.toml: steps: Input should be > 0` for a file,
    a ParameterError (`steps: Input should be > 0`, which the CLI shows as `--steps: ...`) for
    values given directly."""
    problems = []
    for issue in error.errors():
        key = ".".join(str(part) for part in issue["loc"] if not isinstance(part, int)) or "<root>"
        items = [part for part in issue["loc"] if isinstance(part, int)]
        if items:  # a list's item: `seeds: item 1: Input should be a valid integer`
            issue = {**issue, "msg": f"item {items[-1]}: {issue['msg']}"}
        error_inside = issue.get("ctx", {}).get("error")
        if isinstance(error_inside, ParameterError):  # a validator's own, naming its parameters
            problems.extend(error_inside.problems)
        elif issue["type"] == "extra_forbidden":
            renamed = RENAMED_KEYS.get(key.rsplit(".", 1)[-1])
            problems.append((key, f"unknown key; it is now `{renamed}`" if renamed else "unknown key"))
        elif issue["type"] == "missing":
            problems.append((key, f"required (a flag, or `{key}` in the config file)"))
        else:
            problems.append((key, issue["msg"]))
    if source is None:
        return ParameterError(*problems[0], *problems[1:])
    return UserInputError(f"{source}: " + "; ".join(f"{key}: {message}" for key, message in problems))


def build_config(
    model: type[ConfigT],
    config_file: Path | str | None = None,
    section: str | None = None,
    other_sections: Collection[str] = (),
    **overrides: Any,
) -> ConfigT:
    """Defaults < TOML file (its `[section]` table, else its top level less the tables named in
    `other_sections`, which other commands read) < values given here that are not None."""
    values: dict[str, Any] = {}
    source = None
    if config_file is not None:
        values = read_toml(config_file)
        source = str(config_file)
        if section is not None and isinstance(values.get(section), dict):
            values = values[section]
        else:
            values = {
                key: value
                for key, value in values.items()
                if not (key in other_sections and isinstance(value, dict))
            }
    _merge(values, {key: value for key, value in overrides.items() if value is not None})
    try:
        return model.model_validate(values)
    except pydantic.ValidationError as error:
        raise format_validation_error(error, source) from None


def _merge(values: dict[str, Any], overrides: dict[str, Any]) -> None:
    """Overrides into values; a table of overrides sets only its own keys of the file's table."""
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(values.get(key), dict):
            _merge(values[key], value)
        else:
            values[key] = value
