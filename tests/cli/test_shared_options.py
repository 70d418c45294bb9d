"""The README's table of the options the commands share says which commands take each one."""

import re
from pathlib import Path

from cli.main import COMMANDS, load_command

README = Path(__file__).resolve().parents[2] / "README.md"
ROW = re.compile(r"^\| `(?P<option>--[a-z-]+)[^`]*` \| every command(?: but (?P<but>[^|]+))? \|")


def commands():
    """(name, click command) of every command but the groups, whose options are their own."""
    for name in COMMANDS:
        command = load_command(name)
        if not hasattr(command, "commands"):
            yield name, command


def test_each_shared_option_is_taken_by_exactly_the_commands_the_readme_says():
    table = README.read_text().split("### Options the commands share")[1].split("\n#")[0]
    rows = [match for match in map(ROW.match, table.splitlines()) if match]
    assert [row["option"] for row in rows] == ["--run", "--config", "--quiet", "--seed", "--device"]
    for row in rows:
        left_out = re.findall(r"`([a-z -]+)`", row["but"] or "")
        for name, command in commands():
            options = {flag for parameter in command.params for flag in parameter.opts}
            assert (row["option"] in options) == (name not in left_out), (row["option"], name)
