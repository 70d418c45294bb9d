"""Every benchmarks/ script runs at a tiny size and writes its report to a temporary folder (never
over reports/), so a script that no longer runs, or no longer writes the sections of the report it
committed, fails here; and the load note says "above the core count" only when it is."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCHMARKS = ROOT / "benchmarks"
HELPERS = {"machine.py", "synthetic_data.py"}  # imported by the scripts, not run
# a grid of two cells on 200 stays, everything tiny: the experiment benchmark's grid and paper scale
TINY_GRID = """
seeds = [0]
steps = 20
curve_patients = 20
device = "cpu"

[preprocess]
patients = 200
seed = 0

[fit_reward]
steps = 10
eval_every = 5
seed = 0

[algo_configs]
d3qn = { compile = "off" }
d3qn-ec = { n_clusters = 5 }
tabular-q = { n_clusters = 5 }

[evaluate]
ground_truth = true
ground_truth_patients = 20
bootstrap = 10
protocol = "paper"
headline = "wdr"
seed = 0
fqe_refits = 0

[evaluate.fqe]
n_iterations = 2
steps_per_iteration = 5

[evaluate.behaviour]
n_neighbors_grid = [5]

[[blocks]]
name = "figure3"
algos = ["d3qn", "tabular-q"]
rewards = ["hand"]
"""
# script -> (its committed report, the arguments of a tiny run; GRID: the tiny grid's file, SCRATCH:
# a run folder in the test's temporary folder)
TINY = {
    "cli_help.py": ("reports/benchmarks/cli_help.md", ["--runs", "1"]),
    "evaluate.py": (
        "reports/benchmarks/evaluate.md",
        ["--train", "3000", "--val", "600", "--test", "900", "--fqe-iterations", "2", "--fqe-steps", "5"]
        + ["--stays", "300", "--policies", "2", "--large-stays", "400"],
    ),
    "experiment.py": (
        "reports/benchmarks/experiment.md",
        ["--workers", "1", "--grid-config", "GRID", "--paper-config", "GRID", "--jobs", "4"]
        + ["--paper-run", "SCRATCH", "--scaling-seeds", "1,2", "--scaling-steps", "10"]
        + ["--scaling-evaluate-seeds", "2", "--compile", "off"],
    ),
    "learners.py": ("reports/benchmarks/learners.md", ["--algos", "d3qn-h", "--steps", "20"]),
    "maze.py": (  # speed only, as the committed report (its success part: --success-steps N)
        "reports/benchmarks/maze.md",
        ["--warmup", "50", "--speed-steps", "50", "--success-steps", "0"],
    ),
    "minigrid_speed.py": (
        "reports/benchmarks/minigrid.md",
        ["--env", "doorkey-5x5", "--n-envs", "2", "--updates", "2", "--rounds", "1"],
    ),
    "policy.py": (
        "reports/benchmarks/policy.md",
        ["--rounds", "2", "--block-steps", "10", "--transitions", "3000"],
    ),
    "preprocess.py": ("reports/benchmarks/preprocess.md", ["--stays", "60"]),
    "reliability.py": ("reports/reliability.md", ["--examples", "2", "--kills", "0", "--races", "1"]),
    "reward.py": ("reports/benchmarks/reward.md", ["--stays", "100", "--train-steps", "5"]),
    "reward_quality.py": (
        "reports/reward_quality.md",
        ["--patients", "120", "--steps", "10", "--seeds", "0"],
    ),
    "simulator.py": ("reports/benchmarks/simulator.md", ["--patients", "40", "--rollout-patients", "20"]),
    "trainer_step.py": (
        "reports/benchmarks/trainer.md",
        ["--steps", "120", "--repeats", "1", "--blocks", "2", "--seeds", "1"],
    ),
}


def sections(markdown: str) -> list[str]:
    """The report's headings, numbers masked (a tiny run has other sizes)."""
    return [re.sub(r"[\d,.]+", "N", line) for line in markdown.splitlines() if line.startswith("#")]


SCRIPTS = sorted(path.name for path in BENCHMARKS.glob("*.py") if path.name not in HELPERS)


def test_every_script_has_a_tiny_size():
    assert set(SCRIPTS) <= set(TINY)


@pytest.mark.slow
@pytest.mark.benchmark
@pytest.mark.parametrize("script", SCRIPTS)
def test_the_script_runs_at_a_tiny_size_and_writes_the_sections_of_its_report(script, tmp_path):
    committed, arguments = TINY[script]
    grid = tmp_path / "grid.toml"
    grid.write_text(TINY_GRID)
    report = (ROOT / committed).read_bytes()
    out = tmp_path / "report.md"
    command = [
        sys.executable,
        str(BENCHMARKS / script),
        *({"GRID": str(grid), "SCRATCH": str(tmp_path / "run")}.get(a, a) for a in arguments),
    ]
    process = subprocess.Popen(
        [*command, "--out", str(out)], stderr=subprocess.PIPE, text=True, cwd=ROOT, start_new_session=True
    )
    try:
        _, stderr = process.communicate(timeout=600)
    finally:  # the script's own subprocesses (a compile in a fresh process, workers) end with it
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == 0, stderr[-3000:]
    assert (ROOT / committed).read_bytes() == report  # written to --out, not over the committed report
    assert sections(out.read_text()) == sections(report.decode())


@pytest.mark.parametrize("load, shared", [(1.9, False), (2.0, False), (2.1, True)])
def test_the_load_note_says_the_machine_was_shared_only_above_the_core_count(load, shared, monkeypatch):
    sys.path.insert(0, str(BENCHMARKS))
    try:
        import machine
    finally:
        sys.path.remove(str(BENCHMARKS))
    monkeypatch.setattr(machine.os, "getloadavg", lambda: (load, 0.0, 0.0))
    monkeypatch.setattr(machine.os, "cpu_count", lambda: 2)
    note = machine.load_note("at the end")
    assert note.startswith(f"1-minute load average {load:.1f} at the end")
    assert ("above the core count" in note) == shared
