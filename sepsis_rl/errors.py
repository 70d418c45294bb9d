"""The exception types for errors a user can cause.

Their message names the file, column or parameter at fault (and the first bad row where it
applies); the CLI prints it as one line and exits with code 2.
"""

from __future__ import annotations

from collections.abc import Callable


class UserInputError(ValueError):
    """Bad input from the user: a file, a column, an option or a configuration value."""


class ParameterError(UserInputError):
    """Bad values of named parameters (`gamma: must be in (0, 1)`). The core names the Python
    parameter; the CLI shows each problem under the flag that sets it (`--gamma: ...`)."""

    def __init__(self, parameter: str, message: str, *more: tuple[str, str]):
        self.problems: tuple[tuple[str, str], ...] = ((parameter, message), *more)
        super().__init__(self.renamed(lambda name: name))

    def renamed(self, name_of: Callable[[str], str]) -> str:
        """The message with each parameter shown as `name_of(parameter)`."""
        return "; ".join(f"{name_of(name)}: {message}" for name, message in self.problems)
