"""Options every command shares, and the guard that turns user errors into one line + exit 2
(and warnings into one line each)."""

from __future__ import annotations

import functools
import warnings
from pathlib import Path
from typing import Annotated, Any, Callable, Optional

import typer

from sepsis_rl.errors import ParameterError, UserInputError

DEFAULT_RUN = Path("runs/default")  # --run of every command that has one
RunOption = Annotated[Path, typer.Option("--run", help="Run folder that this command reads and writes.")]
SeedOption = Annotated[Optional[int], typer.Option("--seed", help="Random seed (same seed, same numbers).")]
DeviceOption = Annotated[
    Optional[str], typer.Option("--device", help="auto (CUDA when present), cpu, cuda or cuda:N.")
]
ConfigOption = Annotated[
    Optional[Path], typer.Option("--config", help="TOML file of config values; flags override them.")
]
# typer shows a flag's type as a metavar (`--quiet <bool>`), as if it took a value; an empty one hides it
FLAG_METAVAR = ""
QuietOption = Annotated[
    bool, typer.Option("--quiet", help="No progress bars, only the summary.", metavar=FLAG_METAVAR)
]


def guarded(
    command: Callable[..., Any] | None = None, *, flag_of: dict[str, str] | None = None
) -> Callable[..., Any]:
    """Run a command; a UserInputError becomes `error: <message>` on stderr and exit code 2, and a
    warning `warning: <message>` on stderr (not Python's file:line and source line). A
    ParameterError names each parameter by its flag: `flag_of[name]`, else `--name-with-dashes`."""
    if command is None:
        return functools.partial(guarded, flag_of=flag_of)
    flags = flag_of or {}

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with warnings.catch_warnings():
            warnings.showwarning = _warning_line
            try:
                return command(*args, **kwargs)
            except ParameterError as error:
                message = error.renamed(lambda name: flags.get(name, "--" + name.replace("_", "-")))
                typer.echo(f"error: {message}", err=True)
                raise typer.Exit(code=2) from None
            except UserInputError as error:
                typer.echo(f"error: {error}", err=True)
                raise typer.Exit(code=2) from None

    return wrapper


def _warning_line(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    typer.echo(f"warning: {message}", err=True)


def not_implemented(command: str) -> None:
    typer.echo(f"error: `sepsis-rl {command}` is not implemented yet", err=True)
    raise typer.Exit(code=2)


def echo_summary(lines: dict[str, Any] | str) -> None:
    """The short summary a command prints at the end (stdout, so it can be piped)."""
    if isinstance(lines, str):
        typer.echo(lines)
        return
    for key, value in lines.items():
        typer.echo(f"{key}: {value}")
