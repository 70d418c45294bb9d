"""Stage `minigrid`: the online MiniGrid experiment (appendix E.3, Table 8) -> DIR/minigrid/<env>/<method>/.

For each method and seed, PPO is trained online with that method's rewards and evaluated every
`eval_every` env steps; the runs (method x seed) go through the experiment executors' local process
pool, `workers` at a time, and each is kept as it finishes, so that the command resumes where it
stopped (pipelines/run/online_runs.py). Each method's folder holds:

- `curves.csv`: seed, step, episodic_reward and success_rate of the evaluation episodes (and the
  success rate of the latest training episodes);
- `runs.csv`: per seed, the training speed (env steps/s with PPO updates) and the final evaluation;
- `figure.png` and `summary.md`: Table-8-style curves (mean +- sd over seeds) and the summary
  table, for every method whose curves are in DIR/minigrid/<env>/;
- `policy-s<seed>.pt`: the trained actor-critic's weights; `seeds/s<seed>.json`: the seed's curve and
  speed with the key of its settings (what a resumed command reuses); `config.json`.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

import pandas as pd
import torch

from pipelines.run.artifacts import RunFolder, record_stage, save_figure, write_json, write_table, write_text
from pipelines.run.online_curves import (
    CURVE_COLUMNS,
    comparable_curves,
    learning_curves,
    summary_markdown,
    summary_table,
)
from pipelines.run.online_runs import online_job, run_online_jobs, seed_result_path
from pipelines.stages.config import MiniGridConfig
from sepsis_rl.minigrid.config import MiniGridOnlineConfig
from sepsis_rl.minigrid.online import run_online


def run_minigrid(config: MiniGridConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    """Run every method over every seed (reusing the seeds already run with these settings) and
    write DIR/minigrid/<env>/<method>/ for each."""
    torch.set_num_threads(1)  # networks this small gain nothing from intra-op threads; more only contend
    task_folder = run.root / "minigrid" / config.env
    results = run_online_jobs(
        partial(online_job, run_online, MiniGridOnlineConfig, "network"),
        config.online_config().model_dump(mode="json"),
        config.methods,
        config.seeds,
        lambda method: task_folder / method,
        "policy",
        config.workers,
        "minigrid",
        config.steps,
        quiet,
    )
    outputs: list[Path] = []
    for method in config.methods:
        folder = task_folder / method
        curves, runs = [], []
        for seed in config.seeds:
            result = results[method, seed]
            curves.append(result["curve"].assign(method=method, env=config.env, seed=seed))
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
            outputs += [folder / f"policy-s{seed}.pt", seed_result_path(folder, seed)]
        outputs += [
            write_table(folder / "curves.csv", pd.concat(curves)[["method", "env", "seed", *CURVE_COLUMNS]]),
            write_table(folder / "runs.csv", pd.DataFrame(runs)),
            write_json(folder / "config.json", {**config.model_dump(mode="json"), "method": method}),
        ]
    all_curves = comparable_curves(task_folder, {"env": config.env})
    table = summary_table(all_curves, task_folder)
    summary = summary_markdown(
        table,
        f"MiniGrid {config.env}",
        f"{config.eval_episodes} episodes of the stochastic policy every {config.eval_every} env steps",
        "env steps/s (PPO updates)",
    )
    for method in config.methods:
        folder = task_folder / method
        outputs += [
            save_figure(folder / "figure.png", learning_curves(all_curves, f"MiniGrid {config.env}")),
            write_text(folder / "summary.md", summary),
        ]
    record_stage(run, "minigrid", config, None, outputs=outputs)
    ran = table[table["method"].isin(config.methods)]
    return {
        **{f"{row.method} success": row.final_success for row in ran.itertuples()},
        **{f"{row.method} steps/s": f"{row.steps_per_second:.0f}" for row in ran.itertuples()},
        "written": ", ".join(str(task_folder / method) for method in config.methods),
    }
