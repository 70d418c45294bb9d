"""Benchmark of the CLI's start: `sepsis-rl --help` and every `sepsis-rl COMMAND --help` (each
subcommand of a group too), beside `python -c "import torch, sklearn, matplotlib"`, what the stages
import when they run. Each is started `--runs` times, the commands in turn so that a change of load
falls on all of them; the report gives the median wall time and the median CPU time (user + system)
of each process. Writes reports/benchmarks/cli_help.md.

    .venv/bin/python benchmarks/cli_help.py [--runs 7] [--out reports/benchmarks/cli_help.md]
"""

from __future__ import annotations

import argparse
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from machine import load_note

from cli.main import COMMANDS, load_command
from pipelines.run.artifacts import write_text
from sepsis_rl.markdown import markdown_table, number

REPORT = Path("reports/benchmarks/cli_help.md")
SEPSIS_RL = Path(sys.executable).parent / "sepsis-rl"
REFERENCE = [sys.executable, "-c", "import torch, sklearn, matplotlib"]
REFERENCE_LABEL = 'python -c "import torch, sklearn, matplotlib"'


def help_commands() -> list[list[str]]:
    """The arguments of every help: the root's, each command's, each group's subcommands'."""
    commands = [["--help"]]
    for name in COMMANDS:
        commands.append([name, "--help"])
        commands += [[name, sub, "--help"] for sub in getattr(load_command(name), "commands", {})]
    return commands


def timed(argv: list[str]) -> tuple[float, float]:
    """(wall seconds, CPU seconds: user + system) of one process running `argv`."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="starts of each command")
    parser.add_argument("--out", type=Path, default=REPORT, help="the report to write")
    arguments = parser.parse_args()
    runs = arguments.runs
    programs = {"sepsis-rl " + " ".join(args): [str(SEPSIS_RL), *args] for args in help_commands()}
    programs[REFERENCE_LABEL] = REFERENCE
    load_before = load_note("at the start")
    times: dict[str, list[tuple[float, float]]] = {label: [] for label in programs}
    for _ in range(runs):
        for label, argv in programs.items():
            times[label].append(timed(argv))
    medians = {
        label: (
            statistics.median(wall for wall, _ in measured),
            statistics.median(cpu for _, cpu in measured),
        )
        for label, measured in times.items()
    }
    reference_wall = medians[REFERENCE_LABEL][0]
    rows = [
        [f"`{label}`", number(wall), number(cpu), number(wall / reference_wall)]
        for label, (wall, cpu) in medians.items()
    ]
    slowest = max(
        (label for label in medians if label != REFERENCE_LABEL), key=lambda label: medians[label][0]
    )
    text = "\n".join(
        [
            "# Benchmark: the CLI's start",
            "",
            "Command: `.venv/bin/python benchmarks/cli_help.py`",
            "",
            f"Each process started {runs} times, the commands in turn; the median of each. The last row",
            "is what the stages import when they run, which no help imports (tests/cli/test_lazy_commands.py).",
            "",
            markdown_table(
                ["process", "wall time (s)", "CPU time, user + system (s)", "wall / the import's"],
                rows,
                "lrrr",
            ),
            "",
            f"The slowest help: `{slowest}`, {number(medians[slowest][0])} s.",
            f"Python {platform.python_version()} on {platform.machine()}; {load_before}, "
            f"{load_note('at the end')}.",
            "",
        ]
    )
    write_text(arguments.out, text)
    print(text)


if __name__ == "__main__":
    main()
