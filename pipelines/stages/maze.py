"""Stage `maze`: the online PointMaze experiment (section 5.1, Figure 2) -> DIR/maze/<method>/.

For each method and seed, SAC is trained online with that method's rewards and evaluated every
`eval_every` steps; the runs (method x seed) go through the experiment executors' local process
pool, `workers` at a time, and each is kept as it finishes, so that the command resumes where it
stopped (pipelines/run/online_runs.py). Each method's folder holds:

- `curves.csv`: seed, step, episodic_reward and success_rate of the evaluation episodes (and the
  success rate of the latest training episodes), with the maze and reward noise of the run;
- `runs.csv`: per seed, the training speed (env steps/s with SAC updates, after the warm-up) and
  the final evaluation;
- `figure.png` and `summary.md`: Figure-2-style curves (mean +- sd over seeds) and the summary
  table, for every method whose curves in DIR/maze/ share this run's maze and reward noise;
- `actor-s<seed>.pt`: the trained actor's weights; `seeds/s<seed>.json`: the seed's curve and speed
  with the key of its settings (what a resumed command reuses); `config.json`.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

import pandas as pd
import torch

from pipelines.run.artifacts import (
    RunFolder,
    record_stage,
    save_figure,
    write_json,
    write_table,
    write_text,
)
from pipelines.run.online_curves import comparable_curves, learning_curves, summary_markdown, summary_table
from pipelines.run.online_runs import online_job, run_online_jobs, seed_result_path
from pipelines.stages.config import MazeConfig
from sepsis_rl.maze.config import OnlineConfig
from sepsis_rl.maze.online import run_online


def run_maze(config: MazeConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    """Run every method over every seed (reusing the seeds already run with these settings) and
    write DIR/maze/<method>/ for each."""
    torch.set_num_threads(1)  # networks this small gain nothing from intra-op threads; more only contend
    results = run_online_jobs(
        partial(online_job, run_online, OnlineConfig, "actor"),
        config.online_config().model_dump(mode="json"),
        config.methods,
        config.seeds,
        lambda method: run.maze / method,
        "actor",
        config.workers,
        "maze",
        config.steps,
        quiet,
    )
    outputs: list[Path] = []
    for method in config.methods:
        folder = run.maze / method
        curves, runs = [], []
        for seed in config.seeds:
            result = results[method, seed]
            curves.append(
                result["curve"].assign(
                    method=method, maze=config.maze, reward_noise=config.reward_noise, seed=seed
                )
            )
            last = result["curve"].iloc[-1]
            runs.append(
                {
                    "seed": seed,
                    "steps_per_second": result["steps_per_second"],
                    "wall_seconds": result["wall_seconds"],
                    "final_success_rate": last["success_rate"],
                    "final_episodic_reward": last["episodic_reward"],
                }
            )
            outputs += [folder / f"actor-s{seed}.pt", seed_result_path(folder, seed)]
        columns = [
            "method",
            "maze",
            "reward_noise",
            "seed",
            "step",
            "episodic_reward",
            "success_rate",
            "train_success_rate",
        ]
        outputs += [
            write_table(folder / "curves.csv", pd.concat(curves)[columns]),
            write_table(folder / "runs.csv", pd.DataFrame(runs)),
            write_json(folder / "config.json", {**config.model_dump(mode="json"), "method": method}),
        ]
    all_curves = comparable_curves(run.maze, {"maze": config.maze, "reward_noise": config.reward_noise})
    table = summary_table(all_curves, run.maze)
    summary = summary_markdown(
        table,
        f"PointMaze {config.maze}, reward noise {config.reward_noise:g}",
        f"{config.eval_episodes} deterministic episodes every {config.eval_every} steps",
        "env steps/s (SAC updates)",
    )
    for method in config.methods:
        folder = run.maze / method
        outputs += [
            save_figure(folder / "figure.png", learning_curves(all_curves, f"PointMaze {config.maze}")),
            write_text(folder / "summary.md", summary),
        ]
    record_stage(run, "maze", config, None, outputs=outputs)
    ran = table[table["method"].isin(config.methods)]
    return {
        **{f"{row.method} success": row.final_success for row in ran.itertuples()},
        **{f"{row.method} steps/s": f"{row.steps_per_second:.0f}" for row in ran.itertuples()},
        "written": ", ".join(str(run.maze / method) for method in config.methods),
    }
