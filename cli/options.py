"""Typer commands generated from the stages' config models, so an option is defined once: its
config field (type, default, `description`). A command names the fields it exposes as flags; the
help, the default shown and the choices (from the `Literal`, itself built from a registry) come from
the field, and the value goes back into the same field through `build_config`.

Every stage command also takes the shared `--run`, `--config` and `--quiet`, and `--seed` and
`--device` where its config has those fields.

The stage's function is named as `"module:function"` and imported when the command runs, so that a
command's help needs only its config model (pipelines/stages/config.py), not torch or scikit-learn.
"""

from __future__ import annotations

import inspect
import pkgutil
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Optional

import pydantic
import typer
from pydantic_core import PydanticUndefined

from cli.common import (
    DEFAULT_RUN,
    FLAG_METAVAR,
    ConfigOption,
    DeviceOption,
    QuietOption,
    RunOption,
    SeedOption,
    echo_summary,
    guarded,
)
from sepsis_rl.config import StrictConfig, build_config
from sepsis_rl.errors import ParameterError, UserInputError

# Every stage command's `--config` table: one TOML file may hold several, each command reads its own.
SECTIONS: set[str] = set()


@dataclass(frozen=True)
class Flag:
    """One config field as a flag: `field` of the model (`table.field` for a nested config's), shown
    as `name` (default `--field-name`);
    `help` replaces the field's description where the flag reads differently; `parse` turns the
    flag's text into the field's value (e.g. `0,1,2` -> [0, 1, 2])."""

    field: str
    name: str | None = None
    help: str | None = None
    parse: Callable[[str], Any] | None = None

    @property
    def flag(self) -> str:
        return self.name or "--" + self.field.split(".")[-1].replace("_", "-")


def stage_command(
    model: type[StrictConfig],
    pipeline: str,
    *,
    section: str | None,
    flags: list[Flag | str],
    doc: str,
    adjust: Callable[[dict[str, Any], Path | None], dict[str, Any]] | None = None,
    shared: tuple[str, ...] | None = None,
    summary: Callable[[Any], None] = echo_summary,
) -> Callable[..., None]:
    """The typer command `options in -> build_config(model) -> pipeline(config, run, quiet) -> summary`,
    `pipeline` being `"module:function"` (e.g. `"pipelines.stages.evaluate:run_evaluate"`), imported
    only when the command runs.

    `adjust(values, config_file)` may rewrite the collected field values before the config is built
    (e.g. `--seed N` as short for `--seeds N`). `shared` defaults to `--run`, `--config`, `--quiet`
    and `--seed` / `--device` where the model has those fields.
    """
    specs = [Flag(spec) if isinstance(spec, str) else spec for spec in flags]
    if section is not None:
        SECTIONS.add(section)
    fields = {spec.field: _field_info(model, spec.field) for spec in specs}
    if shared is None:
        shared = (
            "run",
            *(name for name in ("seed", "device") if name in model.model_fields),
            "config",
            "quiet",
        )
    flag_of = {spec.field: spec.flag for spec in specs} | {name: f"--{name}" for name in shared}

    def command(**values: Any) -> None:
        run_dir, config_file, quiet = (
            values.pop("run"),
            values.pop("config", None),
            values.pop("quiet", False),
        )
        overrides = {}
        for spec in specs:
            value = values.pop(spec.field.replace(".", "__"))
            if value is not None and spec.parse is not None:
                value = spec.parse(value)
            if isinstance(value, list) and not value:
                value = None
            if value is not None:
                *tables, name = spec.field.split(".")
                table = overrides
                for key in tables:
                    table = table.setdefault(key, {})
                table[name] = value
        overrides.update(values)  # seed, device
        if adjust is not None:
            overrides = adjust(overrides, config_file)
        others = SECTIONS - {section}
        settings = build_config(model, config_file, section=section, other_sections=others, **overrides)
        from pipelines.run.artifacts import RunFolder  # with the stage: neither is needed for --help

        run_stage = pkgutil.resolve_name(pipeline)
        with RunFolder(run_dir).lock() as run:  # one writer per run folder
            summary(run_stage(settings, run, quiet=quiet))

    parameters = [_parameter(spec, fields[spec.field]) for spec in specs]
    parameters += [_shared_parameter(name) for name in shared]
    command.__signature__ = inspect.Signature(parameters)  # type: ignore[attr-defined]
    command.__annotations__ = {parameter.name: parameter.annotation for parameter in parameters}
    command.__doc__ = inspect.cleandoc(doc)
    # where its flags go in a --config file, for docs/cli.md (cli/reference.py): each flag's key
    command.config_model, command.config_section = model, section
    command.config_keys = {spec.field.replace(".", "__"): spec.field for spec in specs} | {
        name: name for name in shared if name in model.model_fields
    }
    return guarded(command, flag_of=flag_of)


def seed_as_seeds(values: dict[str, Any], config_file: Path | None) -> dict[str, Any]:
    """An `adjust` for a config of many seeds: `--seed N` is short for `--seeds N`, and a bad N is
    said under --seed (as one of the seeds it would be blamed on --seeds)."""
    seed = values.pop("seed", None)
    if seed is None:
        return values
    if values.get("seeds") is not None:
        raise UserInputError("--seed and --seeds: give one of them")
    if seed < 0:
        raise ParameterError("seed", f"{seed}: a seed is a whole number >= 0")
    return values | {"seeds": [seed]}


def config_option(model: type[StrictConfig], field: str, name: str | None = None) -> Any:
    """The typer annotation of one config field as a flag (`Optional[T]`, default None), for a
    command that is not a stage: its help, default and choices come from the field."""
    return _parameter(Flag(field, name=name), _field_info(model, field)).annotation


def _field_info(model: type[pydantic.BaseModel], path: str) -> pydantic.fields.FieldInfo:
    """The field `a.b` of a model: field b of the config model that field a holds."""
    head, _, rest = path.partition(".")
    if head not in model.model_fields:
        raise TypeError(f"{model.__name__} has no field {head!r}")
    field = model.model_fields[head]
    return _field_info(field.annotation, rest) if rest else field


def _parameter(spec: Flag, field: pydantic.fields.FieldInfo) -> inspect.Parameter:
    kind, choices = _flag_type(field.annotation, spec.parse is not None)
    help_text = spec.help or field.description
    if help_text is None:
        raise TypeError(f"field {spec.field!r} has no description to show as {spec.flag}'s help")
    if choices:
        help_text += f" ({', '.join(choices)})"
    decls = [spec.flag]
    if kind is bool:
        decls = [f"{spec.flag}/--no-{spec.flag.removeprefix('--')}"]
    option = typer.Option(
        *decls,
        help=help_text,
        show_default=_default_text(field),
        metavar=FLAG_METAVAR if kind is bool else None,
    )
    return inspect.Parameter(
        spec.field.replace(".", "__"),
        inspect.Parameter.KEYWORD_ONLY,
        default=None,
        annotation=Annotated[Optional[kind], option],
    )


def _shared_parameter(name: str) -> inspect.Parameter:
    annotation, default = {
        "run": (RunOption, DEFAULT_RUN),
        "seed": (SeedOption, None),
        "device": (DeviceOption, None),
        "config": (ConfigOption, None),
        "quiet": (QuietOption, False),
    }[name]
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=annotation)


def _flag_type(annotation: Any, parsed: bool) -> tuple[Any, list[str]]:
    """The type typer parses (`X | None` -> X) and the choices to list in the help. A Literal is
    read as text and checked by the config, so a wrong choice is one line naming the flag."""
    arguments = [arg for arg in typing.get_args(annotation) if arg is not type(None)]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType) and len(arguments) == 1:
        annotation = arguments[0]
    item = typing.get_args(annotation)[0] if typing.get_origin(annotation) is list else annotation
    choices = [str(choice) for choice in typing.get_args(item)] if typing.get_origin(item) is Literal else []
    if parsed or typing.get_origin(annotation) is Literal:
        return str, choices
    if annotation in (bool, int, float, str, Path):
        return annotation, []
    if typing.get_origin(annotation) is list:
        return list[_flag_type(item, False)[0]], choices
    raise TypeError(f"no flag type for a field of type {annotation!r}: give the Flag a parse function")


def _default_text(field: pydantic.fields.FieldInfo) -> str | bool:
    default = field.get_default(call_default_factory=True)
    if default is PydanticUndefined:
        return False
    if default is None:
        return False
    if isinstance(default, bool):
        return "on" if default else "off"
    if isinstance(default, list):
        return ",".join(str(item) for item in default) or False
    return str(default)
