"""The one exception type for errors a user can cause.

Its message names the file, column or option at fault (and the first bad row where it applies);
the CLI prints it as one line and exits with code 2.
"""


class UserInputError(ValueError):
    """Bad input from the user: a file, a column, an option or a configuration value."""
