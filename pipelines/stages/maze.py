"""Stage `maze`: the online PointMaze experiment (section 5.1, Figure 2) -> DIR/maze/<method>/.

For each method and seed, SAC is trained online with that method's rewards and evaluated every
`eval_every` steps. Each method's folder holds:

- `curves.csv`: seed, step, episodic_reward and success_rate of the evaluation episodes (and the
  success rate of the latest training episodes), with the maze and reward noise of the run;
- `runs.csv`: per seed, the training speed (env steps/s with SAC updates, after the warm-up) and
  the final evaluation;
- `figure.png` and `summary.md`: Figure-2-style curves (mean +- sd over seeds) and the summary
  table, for every method whose curves in DIR/maze/ share this run's maze and reward noise;
- `actor-s<seed>.pt`: the trained actor's weights; `config.json`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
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
from pipelines.run.progress import progress_bar
from pipelines.stages.config import MazeConfig
from sepsis_rl.errors import UserInputError
from sepsis_rl.maze.online import run_online
from sepsis_rl.runtime import save_tensors


def run_maze(config: MazeConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    """Run every method over every seed and write DIR/maze/<method>/ for each."""
    torch.set_num_threads(1)  # networks this small gain nothing from intra-op threads; more only contend
    online = config.online_config()
    outputs: list[Path] = []
    for method in config.methods:
        folder = run.maze / method
        curves, runs = [], []
        for seed in config.seeds:
            with progress_bar(f"maze {method} seed {seed}", total=config.steps, quiet=quiet) as progress:
                result = run_online(online, method, seed, progress)
            curves.append(
                result.curve.assign(
                    method=method, maze=config.maze, reward_noise=config.reward_noise, seed=seed
                )
            )
            last = result.curve.iloc[-1]
            runs.append(
                {
                    "seed": seed,
                    "steps_per_second": result.steps_per_second,
                    "wall_seconds": result.wall_seconds,
                    "final_success_rate": last["success_rate"],
                    "final_episodic_reward": last["episodic_reward"],
                }
            )
            actor_path = folder / f"actor-s{seed}.pt"
            save_tensors(result.agent.actor.state_dict(), actor_path)
            outputs.append(actor_path)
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
    all_curves = comparable_curves(run, config.maze, config.reward_noise)
    table = summary_table(all_curves, run)
    for method in config.methods:
        folder = run.maze / method
        outputs += [
            save_figure(folder / "figure.png", learning_curves(all_curves, config.maze)),
            write_text(folder / "summary.md", summary_markdown(table, config)),
        ]
    record_stage(run, "maze", config, None, outputs=outputs)
    ran = table[table["method"].isin(config.methods)]
    return {
        **{f"{row.method} success": row.final_success for row in ran.itertuples()},
        **{f"{row.method} steps/s": f"{row.steps_per_second:.0f}" for row in ran.itertuples()},
        "written": ", ".join(str(run.maze / method) for method in config.methods),
    }


def comparable_curves(run: RunFolder, maze: str, reward_noise: float) -> pd.DataFrame:
    """Every method's curves in DIR/maze/ run on this maze with this reward noise."""
    frames = []
    for path in sorted(run.maze.glob("*/curves.csv")):
        frame = pd.read_csv(path)
        if not {"method", "maze", "reward_noise", "seed", "step", "success_rate"} <= set(frame.columns):
            raise UserInputError(f"{path}: not a maze curves file (columns {', '.join(frame.columns)})")
        frames.append(frame[(frame["maze"] == maze) & np.isclose(frame["reward_noise"], reward_noise)])
    return pd.concat(frames, ignore_index=True)


def summary_table(curves: pd.DataFrame, run: RunFolder) -> pd.DataFrame:
    """Per method: final evaluation (mean and sd over seeds), mean success over all evaluations
    (the area under the success curve), and the training speed."""
    rows = []
    for method, frame in curves.groupby("method", sort=False):
        final = frame[frame["step"] == frame["step"].max()]
        per_seed_auc = frame.groupby("seed")["success_rate"].mean()
        speed = pd.read_csv(run.maze / method / "runs.csv")["steps_per_second"]
        rows.append(
            {
                "method": method,
                "seeds": final["seed"].nunique(),
                "steps": int(frame["step"].max()),
                "final_success": f"{final['success_rate'].mean():.2f} ± {final['success_rate'].std(ddof=0):.2f}",
                "final_episodic_reward": f"{final['episodic_reward'].mean():.2f} ± "
                f"{final['episodic_reward'].std(ddof=0):.2f}",
                "mean_success_over_evaluations": f"{per_seed_auc.mean():.2f} ± {per_seed_auc.std(ddof=0):.2f}",
                "steps_per_second": float(speed.mean()),
            }
        )
    return pd.DataFrame(rows)


def summary_markdown(table: pd.DataFrame, config: MazeConfig) -> str:
    header = [
        "method",
        "seeds",
        "steps",
        "final success",
        "final episodic reward",
        "mean success over evaluations",
        "env steps/s (SAC updates)",
    ]
    lines = [
        f"# PointMaze {config.maze}, reward noise {config.reward_noise:g}",
        "",
        f"Evaluation: {config.eval_episodes} deterministic episodes every {config.eval_every} steps; "
        "mean ± sd over seeds.",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for row in table.itertuples():
        lines.append(
            f"| {row.method} | {row.seeds} | {row.steps} | {row.final_success} | "
            f"{row.final_episodic_reward} | {row.mean_success_over_evaluations} | "
            f"{row.steps_per_second:.0f} |"
        )
    return "\n".join(lines) + "\n"


def learning_curves(curves: pd.DataFrame, maze: str):
    """Figure 2: average episodic reward and success rate against env steps, mean +- sd over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(11, 4))
    for method, frame in curves.groupby("method", sort=False):
        for axis, column in zip(axes, ("episodic_reward", "success_rate")):
            by_step = frame.groupby("step")[column]
            mean, sd = by_step.mean(), by_step.std(ddof=0)
            axis.plot(mean.index, mean.to_numpy(), label=method)
            axis.fill_between(mean.index, (mean - sd).to_numpy(), (mean + sd).to_numpy(), alpha=0.2)
    for axis, label in zip(axes, ("average episodic reward", "success rate")):
        axis.set_xlabel("environment steps")
        axis.set_ylabel(label)
        axis.set_title(f"PointMaze {maze}: {label}")
    axes[1].legend()
    return figure
