"""Benchmark the experiment grid: cells per hour with each executor, the executor's own cost per
job, and the paper-scale pipeline of one cell, extrapolated to the paper's 10 seeds.

    .venv/bin/python benchmarks/experiment.py [--workers 2] [--paper-reward-steps 1000] [--paper-policy-steps 5000]
        [--grid-config pipelines/configs/paper_small.toml] [--paper-config pipelines/configs/paper.toml]
        [--jobs 400] [--compile on]

1. The same grid (paper_small.toml's Figure 3 learners on the hand reward, 2 seeds: 10 cells) with
   the local pool and with Ray, side by side: the shared stages (preprocess, the KNN physician) are
   made once, then each executor runs every cell of its own copy of that run folder.
2. Overhead: the executor's start (a pool of workers; `ray.init`), and 400 no-op jobs less one,
   per job.
3. Paper scale (17,898 stays, paper.toml's settings), each stage timed: fit-reward at two lengths
   and d3qn-ec (compiled) at two lengths give a rate and a fixed cost, which extrapolate to Table
   5's 30,000 and 70,000 steps; the first cell's evaluate (the KNN physician searched) and a second
   one (cached) give the per-cell cost, extrapolated to the paper's 10 seeds on one and on two
   workers.

Writes reports/benchmarks/experiment.md.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import torch
from machine import shared_note

from pipelines.run.artifacts import RunFolder, write_text
from pipelines.stages.config import RelabelConfig, TrainPolicyConfig
from pipelines.stages.evaluate import run_evaluate
from pipelines.stages.fit_reward import run_fit_reward
from pipelines.stages.preprocess import run_preprocess
from pipelines.stages.relabel import run_relabel
from pipelines.stages.train_policy import run_train_policy
from pipelines.studies.executors import LocalExecutor, RayExecutor
from pipelines.studies.experiment import ExperimentConfig, run_experiment
from sepsis_rl.config import build_config
from sepsis_rl.markdown import markdown_table

CONFIGS = Path(__file__).resolve().parent.parent / "pipelines" / "configs"
GRID_CELLS = "*-hand-s*"  # Figure 3's five learners on the hand reward, 2 seeds: no reward model needed
PREPARE_CELL = "d3qn-hand-s0"  # the prepared run's one cell (preprocess and the KNN physician come with it)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--paper-reward-steps", type=int, default=1000)
    parser.add_argument("--paper-policy-steps", type=int, default=5000)
    parser.add_argument(
        "--grid-config", type=Path, default=CONFIGS / "paper_small.toml", help="part 1's grid"
    )
    parser.add_argument("--paper-config", type=Path, default=CONFIGS / "paper.toml", help="part 3's settings")
    parser.add_argument("--jobs", type=int, default=400, help="no-op jobs per executor (part 2)")
    parser.add_argument("--compile", choices=["on", "off"], default="on", help="part 3's d3qn-ec")
    parser.add_argument("--out", type=Path, default=Path("reports/benchmarks/experiment.md"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    load_start = os.getloadavg()
    with tempfile.TemporaryDirectory() as scratch:
        grid = executor_rows(Path(scratch), args.grid_config, args.workers)
        overhead = overhead_rows(args.workers, args.jobs)
        paper = paper_scale_rows(
            Path(scratch), args.paper_config, args.paper_reward_steps, args.paper_policy_steps, args.compile
        )
    command = (
        f"`.venv/bin/python benchmarks/experiment.py --workers {args.workers} --paper-reward-steps "
        f"{args.paper_reward_steps} --paper-policy-steps {args.paper_policy_steps}`"
    )
    write_text(args.out, render(command, grid, overhead, paper, load_start, os.getloadavg()))
    print(args.out.read_text())


def executor_rows(scratch: Path, grid_config: Path, workers: int) -> list[tuple[str, int, float]]:
    """(executor, cells, seconds) of the same cells on copies of one prepared run folder."""
    config = build_config(ExperimentConfig, grid_config)
    prepared = RunFolder(scratch / "prepared")
    run_experiment(config, prepared, LocalExecutor(workers), only=PREPARE_CELL, quiet=True)
    rows = []
    for name, executor in (("local", LocalExecutor(workers)), ("ray", RayExecutor(None, workers))):
        run = RunFolder(scratch / name)
        shutil.copytree(prepared.root, run.root, symlinks=True)
        shutil.rmtree(run.root / "experiment" / "cells")  # every cell to run again, the shared stages kept
        started = time.perf_counter()
        summary = run_experiment(config, run, executor, only=GRID_CELLS, quiet=True)
        seconds = time.perf_counter() - started
        if summary["failed"]:
            raise RuntimeError(f"{name}: {summary}")
        rows.append((name, int(summary["cells"].split()[0]), seconds))
    return rows


def overhead_rows(workers: int, jobs: int) -> list[tuple[str, float, float]]:
    """(executor, seconds to start it, seconds per no-op job on it once started). The pool starts
    anew for every map: its start is one job's time; Ray's is `ray.init`, timed on its own, and its
    jobs then run on the instance already up."""
    import ray

    def run(executor, count: int) -> float:
        started = time.perf_counter()
        outcomes = list(executor.map(math.sqrt, [float(index) for index in range(count)]))
        assert all(outcome.error is None for _, outcome in outcomes)
        return time.perf_counter() - started

    one, many = run(LocalExecutor(workers), 1), run(LocalExecutor(workers), jobs + 1)
    rows = [("local", one, (many - one) / jobs)]
    started = time.perf_counter()
    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    start = time.perf_counter() - started
    try:
        one, many = run(RayExecutor(None, workers), 1), run(RayExecutor(None, workers), jobs + 1)
    finally:
        ray.shutdown()
    rows.append(("ray", start, (many - one) / jobs))
    return rows


def _timed(function, *args) -> float:
    started = time.perf_counter()
    function(*args)
    return time.perf_counter() - started


def paper_scale_rows(
    scratch: Path, paper_config: Path, reward_steps: int, policy_steps: int, compile: str
) -> dict[str, float]:
    """Seconds of each stage of one cell at the paper's scale, with paper.toml's settings."""
    config = build_config(ExperimentConfig, paper_config)
    run = RunFolder(scratch / "paper")
    seconds = {"preprocess": _timed(run_preprocess, config.preprocess, run, True)}
    for steps in (reward_steps // 2, reward_steps):
        fit = config.fit_reward.model_copy(update={"steps": steps, "patience": 10**6, "device": "cpu"})
        seconds[f"fit-reward {steps}"] = _timed(run_fit_reward, fit, run, True)
    seconds["relabel"] = _timed(run_relabel, RelabelConfig(device="cpu"), run, True)
    # a first, untimed run fills torch.compile's on-disk cache, so both timed lengths pay the same
    # warm compile (as every cell after a grid's first does) and their difference is the step rate
    for steps, timed in ((policy_steps // 2, False), (policy_steps // 2, True), (policy_steps, True)):
        train = TrainPolicyConfig(
            algo="d3qn-ec",
            reward="preference",
            seeds=[0],
            steps=steps,
            device="cpu",
            compile=compile,  # on: as the paper's 70,000 steps run (compile auto: on from 10,000)
            name=f"d3qn-ec-preference-{steps}" if timed else "d3qn-ec-preference-warmup",
        )
        elapsed = _timed(run_train_policy, train, run, True)
        seconds[f"train {steps}" if timed else "train cold compile"] = elapsed
    for index, steps in enumerate((policy_steps, policy_steps // 2)):
        evaluate = config.evaluate.model_copy(
            update={"policies": [f"d3qn-ec-preference-{steps}-s0"], "name": f"cell-{index}", "device": "cpu"}
        )
        seconds[f"evaluate {'first' if index == 0 else 'second'}"] = _timed(run_evaluate, evaluate, run, True)
    seconds["reward_steps"], seconds["policy_steps"] = reward_steps, policy_steps
    return seconds


def _extrapolate(short: float, long: float, steps: int, target: int) -> tuple[str, float]:
    """(how, seconds at `target` steps) from the times at steps / 2 and steps. Where noise makes the
    longer run no slower, the rate is not measurable: the upper bound `long / steps` per step, with
    no fixed cost, is used instead."""
    rate = (long - short) / (steps - steps // 2)
    if rate <= 0:
        return (
            f"upper bound: the {steps:,}-step run's time per step (the two lengths differ by less than the noise)",
            (long / steps * target),
        )
    fixed = max(long - rate * steps, 0.0)
    return f"fixed {fixed:.1f} s", fixed + rate * target


def render(command, grid, overhead, paper, load_start, load_end) -> str:
    lines = [
        "# Benchmark: the experiment grid\n",
        f"Regenerate: {command}\n",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, one torch thread per "
        f"worker. Load average (1, 5, 15 min) {', '.join(f'{value:.1f}' for value in load_start)} at the start, "
        f"{', '.join(f'{value:.1f}' for value in load_end)} at the end"
        + shared_note(max(load_start[0], load_end[0]))
        + "; the ratios, measured side by side in this run, are what to read.\n",
        "## Cells per hour: the same grid with each executor\n",
        f"paper_small.toml's cells `{GRID_CELLS}` (Figure 3's learners on the hand reward, 2 seeds), the shared "
        "stages made once before; each cell trains one seed and evaluates it with ground truth.\n",
        markdown_table(
            ["executor", "cells", "wall s", "cells per hour", "time / local's"],
            (
                [
                    name,
                    cells,
                    f"{seconds:.1f}",
                    f"{3600 * cells / seconds:.0f}",
                    f"{seconds / grid[0][2]:.2f}",
                ]
                for name, cells, seconds in grid
            ),
            align="lrrrr",
        ),
        "",
        "## The executor's own cost\n",
        markdown_table(
            ["executor", "start (pool: with one no-op job), s", "each further no-op job, ms"],
            ([name, f"{start:.2f}", f"{1000 * per_job:.1f}"] for name, start, per_job in overhead),
            align="lrr",
        ),
        "",
        "Against cells of tens of seconds to minutes, either executor's cost per cell is small; the start "
        "(spawning workers that import torch, or a Ray instance) is paid once per grid phase.\n",
    ]
    reward_steps, policy_steps = int(paper["reward_steps"]), int(paper["policy_steps"])
    fit_how, fit_full = _extrapolate(
        paper[f"fit-reward {reward_steps // 2}"], paper[f"fit-reward {reward_steps}"], reward_steps, 30_000
    )
    train_how, train_full = _extrapolate(
        paper[f"train {policy_steps // 2}"], paper[f"train {policy_steps}"], policy_steps, 70_000
    )
    first, second = paper["evaluate first"], paper["evaluate second"]
    physician_search = max(first - second, 0.0)
    cold_compile = max(paper["train cold compile"] - paper[f"train {policy_steps // 2}"], 0.0)
    shared = paper["preprocess"] + fit_full + paper["relabel"] + physician_search + cold_compile
    total = shared + 10 * (train_full + second)
    lines += [
        "## Paper scale: 17,898 stays, one cell timed, 10 seeds extrapolated\n",
        "paper.toml's settings (Table 5; evaluate with ground truth on 2,000 patients and the paper's protocol). "
        "Each length-dependent stage is timed at two lengths: the difference gives its rate, the rest its fixed cost.\n",
        markdown_table(
            ["stage", "measured", "s", "extrapolated to the paper", "s"],
            [
                [
                    "preprocess (generate and aggregate 17,898 stays)",
                    "all",
                    f"{paper['preprocess']:.1f}",
                    "the same",
                ]
                + [f"{paper['preprocess']:.1f}"],
                ["fit-reward (preference)", f"{reward_steps // 2:,} and {reward_steps:,} steps"]
                + [
                    f"{paper[f'fit-reward {reward_steps // 2}']:.1f}, {paper[f'fit-reward {reward_steps}']:.1f}"
                ]
                + [f"30,000 steps ({fit_how})", f"{fit_full:.1f}"],
                ["relabel", "all splits", f"{paper['relabel']:.1f}", "the same", f"{paper['relabel']:.1f}"],
                ["train-policy d3qn-ec, compiled", f"{policy_steps // 2:,} and {policy_steps:,} steps"]
                + [f"{paper[f'train {policy_steps // 2}']:.1f}, {paper[f'train {policy_steps}']:.1f}"]
                + [f"70,000 steps ({train_how}; compile cache warm)", f"{train_full:.1f}"],
                ["train-policy, the first run (compile cache cold)", f"{policy_steps // 2:,} steps"]
                + [f"{paper['train cold compile']:.1f}", "once per machine: its extra over the warm run"]
                + [f"{cold_compile:.1f}"],
                ["evaluate, first cell (KNN physician searched)", "one policy", f"{first:.1f}"]
                + ["once per grid: the search", f"{physician_search:.1f}"],
                [
                    "evaluate, a later cell (physician cached)",
                    "one policy",
                    f"{second:.1f}",
                    "per seed",
                    f"{second:.1f}",
                ],
                ["**the paper's 10 seeds, one worker**", "", ""]
                + [
                    "preprocess + fit + relabel + search + cold compile + 10 x (train + evaluate)",
                    f"**{total:.0f}**",
                ],
            ],
            align="llrlr",
        ),
        "",
        f"10 seeds end to end: {total / 60:.1f} minutes on one worker; with two workers (2 cells at a time, "
        f"the shared stages still one after another) about "
        f"{(shared + 5 * (train_full + second)) / 60:.1f} minutes.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
