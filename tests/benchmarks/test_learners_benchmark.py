"""The learners benchmark's report from a hand-made results table: each learner's verdict against
the 5-minute goal, none for a shortened run, and the count of those met."""

from __future__ import annotations

import pandas as pd

from tests.benchmarks.benchmark_scripts import load_script

benchmark = load_script("learners.py", "learners_benchmark")

MACHINE = {"patients": 5000, "machine": "x86_64", "cores": 2, "torch": "2.13.0+cpu", "command": "CMD"}


def results(load_end: float = 1.5) -> pd.DataFrame:
    rows = [
        {"algo": "mb-ppo", "steps": 1000, "default_steps": True, "wall_s": 207.3, "cpu_s": 380.0},
        {"algo": "moe", "steps": 70000, "default_steps": True, "wall_s": 301.0, "cpu_s": 590.0},
        {"algo": "tql-history", "steps": None, "default_steps": True, "wall_s": 40.0, "cpu_s": 70.0},
        {"algo": "d3qn-h", "steps": 20, "default_steps": False, "wall_s": 999.0, "cpu_s": 10.0},
    ]
    return pd.DataFrame(rows).assign(**MACHINE, load_end=load_end)


def rows_of(report: str) -> dict[str, list[str]]:
    table = [line.strip("|").split("|") for line in report.splitlines() if line.startswith("| ")][1:]
    return {cells[0].strip(): [cell.strip() for cell in cells[1:]] for cells in table}


def test_each_learner_is_judged_against_five_minutes_of_wall_time():
    report = benchmark.render(results())
    rows = rows_of(report)
    assert rows["mb-ppo"] == ["1,000", "207", "380", "met"]
    assert rows["moe"][-1] == "**missed**"  # 301 s: over 300 by a second is over
    assert rows["tql-history"][0] == "none (solved)"
    assert rows["d3qn-h"][-1] == "no verdict (not its default steps)"
    # the shortened run is left out of the count
    assert (
        "2 of 3 learners trained at their default steps within the goal of 5 minutes; slowest moe." in report
    )
    assert "Regenerate: `CMD`" in report


def test_the_machine_is_called_shared_only_when_the_load_was_above_its_cores():
    assert "other jobs shared the machine" not in benchmark.render(results(load_end=1.5))
    assert "other jobs shared the machine" in benchmark.render(results(load_end=3.2))
