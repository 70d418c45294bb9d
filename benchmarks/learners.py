"""Benchmark of `sepsis-rl train-policy` for each learner at its default steps on the demo cohort:
issue 22's goal that every baseline trains in under 5 minutes on 2 cores. Writes
reports/benchmarks/learners.md from its table reports/benchmarks/data/learners.csv.

The demo cohort is `sepsis-rl demo`'s preprocess (pipelines/configs/demo.toml: 5,000 simulated
stays, seed 0), made once in a temporary folder. Each learner is then trained by the CLI as a user
runs it, in a process of its own, one after another: `train-policy --algo A --reward hand` (the
hand reward needs no reward model), one seed, its default steps and every other default. Wall time
is the process's; CPU time is its user + system time over all its threads (so a share of it spent
waiting for other jobs on the machine shows as wall time above CPU time / cores).

    .venv/bin/python benchmarks/learners.py [--algos d3qn-h,d3qn-a,tql-history,moe,mb-ppo,d3qn-ec]
        [--steps N] [--render-only]

`--steps` shortens every learner's training (a smoke run): the report then gives no verdict.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import pandas as pd
import torch
from machine import shared_note

from pipelines.run.artifacts import write_text
from sepsis_rl.markdown import markdown_table

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "pipelines" / "configs" / "demo.toml"
SEPSIS_RL = [str(Path(sys.executable).parent / "sepsis-rl")]  # the command a user runs
# issue 22's five baselines, and the paper's learner beside them for scale
ALGOS = "d3qn-h,d3qn-a,tql-history,moe,mb-ppo,d3qn-ec"
GOAL_SECONDS = 300


def demo_cohort(run: Path) -> dict:
    """`preprocess` of the demo cohort into `run`; its settings."""
    settings = tomllib.loads(DEMO.read_text())["preprocess"]
    command = ["preprocess", "--patients", str(settings["patients"]), "--seed", str(settings["seed"])]
    subprocess.run([*SEPSIS_RL, *command, "--run", str(run), "--quiet"], check=True, cwd=ROOT)
    return settings


def train(run: Path, algo: str, steps: int | None) -> dict:
    """One `train-policy` process of `algo` on `run`: its wall and CPU seconds and the steps it trained."""
    command = [*SEPSIS_RL, "train-policy", "--algo", algo, "--reward", "hand", "--run", str(run), "--quiet"]
    if steps is not None:
        command += ["--steps", str(steps)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    subprocess.run(command, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    trained = pd.read_json(run / "policies" / f"{algo}-hand-s0" / "config.json", typ="series")["config"]
    length = trained.get("steps", trained.get("iterations"))
    return {"algo": algo, "steps": length, "default_steps": steps is None, "wall_s": wall, "cpu_s": cpu}


def render(table: pd.DataFrame) -> str:
    """The report from the results table (one row per learner, the machine in every row)."""
    first = table.iloc[0]
    machine = (
        f"{first['machine']}, {first['cores']} cores, torch {first['torch']}; 1-minute load average "
        f"{first['load_end']:.1f} at the end of the run{shared_note(first['load_end'])}."
    )
    rows = []
    for row in table.itertuples():
        if not row.default_steps:
            verdict = "no verdict (not its default steps)"
        else:
            verdict = "met" if row.wall_s < GOAL_SECONDS else "**missed**"
        steps = f"{int(row.steps):,}" if pd.notna(row.steps) else "none (solved)"
        rows.append([row.algo, steps, f"{row.wall_s:.0f}", f"{row.cpu_s:.0f}", verdict])
    defaults = table[table["default_steps"].astype(bool)]
    met = int((defaults["wall_s"] < GOAL_SECONDS).sum())
    summary = (
        f"{met} of {len(defaults)} learners trained at their default steps within the goal of "
        f"{GOAL_SECONDS // 60} minutes"
        + (f"; slowest {defaults.loc[defaults['wall_s'].idxmax(), 'algo']}" if len(defaults) else "")
        + "."
    )
    return "\n".join(
        [
            "# Benchmark: each learner's default training on the demo cohort",
            "",
            f"Regenerate: `{first['command']}` (`--render-only` rebuilds this file from its table, "
            "reports/benchmarks/data/learners.csv)",
            "",
            machine,
            "",
            "`sepsis-rl train-policy --algo A --reward hand` on the demo cohort (`sepsis-rl demo`'s "
            f"preprocess, pipelines/configs/demo.toml: {int(first['patients']):,} simulated stays), one seed, every other option at its default, each "
            "learner in a process of its own, one after another. Steps: gradient steps (d3qn-a: d3qn's, "
            "after its autoencoder's; mb-ppo: PPO updates, after its environment model's and behaviour "
            "clone's; tql-history and tabular-q have none: k-means, then value iteration to the fixed "
            "point). Goal (issue 22): under 5 minutes of wall time on 2 cores.",
            "",
            summary,
            "",
            markdown_table(["algo", "steps", "wall s", "CPU s", "under 5 minutes"], rows),
            "",
        ]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", default=ALGOS, help="comma-separated learners")
    parser.add_argument("--steps", type=int, default=None, help="every learner's steps (default: its own)")
    parser.add_argument("--render-only", action="store_true", help="rebuild from the committed table")
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks" / "learners.md")
    args = parser.parse_args()
    table_path = args.out.parent / "data" / "learners.csv"
    if not args.render_only:
        command = ".venv/bin/python benchmarks/learners.py"
        if args.algos != ALGOS or args.steps is not None:
            command += f" --algos {args.algos}" + (f" --steps {args.steps}" if args.steps else "")
        with tempfile.TemporaryDirectory() as folder:
            run = Path(folder) / "demo"
            settings = demo_cohort(run)
            rows = [train(run, algo, args.steps) for algo in args.algos.split(",")]
        table = pd.DataFrame(rows).assign(
            patients=settings["patients"],
            machine=platform.machine(),
            cores=os.cpu_count(),
            torch=torch.__version__,
            load_end=os.getloadavg()[0],
            command=command,
        )
        write_text(table_path, table.to_csv(index=False))
    text = render(pd.read_csv(table_path))
    print(text)
    write_text(args.out, text)


if __name__ == "__main__":
    main()
