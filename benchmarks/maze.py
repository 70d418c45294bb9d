"""PointMaze benchmark: training speed of every method side by side, then success at equal steps.

    .venv/bin/python benchmarks/maze.py                      # the reduced budget below
    .venv/bin/python benchmarks/maze.py --success-steps 0    # speed only (about a minute)

1. Speed: env steps/s with one SAC update per step, after the warm-up and without evaluation, one
   seed per method, all in this one process (so the ratios compare). The reward models' share of
   the time is reported too; their first update (the end of the warm-up) is inside the window.
2. Success: every method over `--seeds` seeds for `--success-steps` steps on `--maze`, evaluated
   on `--eval-episodes` deterministic episodes every `--eval-every` steps.

Writes reports/benchmarks/maze.md. Numbers taken on a shared machine are pessimistic.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import pandas as pd
import torch
from machine import load_note

from sepsis_rl.markdown import markdown_table
from sepsis_rl.maze.config import METHODS, OnlineConfig
from sepsis_rl.maze.online import run_online

REPORT = Path("reports/benchmarks/maze.md")


def measure_speed(maze: str, warmup: int, timed_steps: int) -> pd.DataFrame:
    rows = []
    for method in METHODS:
        config = OnlineConfig(
            maze=maze,
            steps=warmup + timed_steps,
            eval_every=warmup + timed_steps,
            eval_episodes=1,
            device="cpu",
            sac={"warmup_steps": warmup},
        )
        result = run_online(config, method, seed=0)
        rows.append(
            {
                "method": method,
                "steps_per_second": result.steps_per_second,
                "reward_model_share": result.credit_seconds * result.steps_per_second / timed_steps,
            }
        )
    table = pd.DataFrame(rows)
    table["ratio_to_sac"] = (
        table["steps_per_second"] / table.loc[table["method"] == "sac", "steps_per_second"].item()
    )
    return table


def measure_success(
    maze: str, steps: int, warmup: int, seeds: list[int], eval_every: int, eval_episodes: int
) -> tuple[pd.DataFrame, pd.DataFrame]:
    curves = []
    for method in METHODS:
        for seed in seeds:
            config = OnlineConfig(
                maze=maze,
                steps=steps,
                eval_every=eval_every,
                eval_episodes=eval_episodes,
                device="cpu",
                sac={"warmup_steps": warmup},
            )
            curves.append(run_online(config, method, seed).curve.assign(method=method, seed=seed))
            print(
                f"  {method} seed {seed}: final success {curves[-1]['success_rate'].iloc[-1]:.2f}", flush=True
            )
    curves = pd.concat(curves, ignore_index=True)
    final = curves[curves["step"] == steps]
    per_seed_mean = (
        curves[curves["step"] > 0].groupby(["method", "seed"])["success_rate"].mean().reset_index()
    )
    table = pd.DataFrame(
        {
            "method": list(METHODS),
            "final_success_mean": [final.loc[final["method"] == m, "success_rate"].mean() for m in METHODS],
            "final_success_sd": [
                final.loc[final["method"] == m, "success_rate"].std(ddof=0) for m in METHODS
            ],
            "final_reward_mean": [final.loc[final["method"] == m, "episodic_reward"].mean() for m in METHODS],
            "final_reward_sd": [
                final.loc[final["method"] == m, "episodic_reward"].std(ddof=0) for m in METHODS
            ],
            "success_over_evaluations": [
                per_seed_mean.loc[per_seed_mean["method"] == m, "success_rate"].mean() for m in METHODS
            ],
        }
    )
    return table, curves


def markdown(
    speed: pd.DataFrame, success: pd.DataFrame | None, args: argparse.Namespace, seconds: float
) -> str:
    lines = [
        "# PointMaze benchmark",
        "",
        f"`.venv/bin/python benchmarks/maze.py --maze {args.maze} --warmup {args.warmup} "
        f"--speed-steps {args.speed_steps} --success-steps {args.success_steps} --seeds {args.seeds} "
        f"--eval-every {args.eval_every} --eval-episodes {args.eval_episodes}`",
        "",
        f"Machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} torch thread, CPU; {seconds / 60:.1f} min in all; {load_note('at the end')}; "
        "the ratios were measured in one process, one after the other.",
        "",
        f"## Speed: env steps/s with one SAC update per step ({args.speed_steps} steps after a "
        f"{args.warmup}-step warm-up, {args.maze})",
        "",
        markdown_table(
            ["method", "steps/s", "ratio to sac", "share of time in reward model"],
            (
                [
                    row.method,
                    f"{row.steps_per_second:.0f}",
                    f"{row.ratio_to_sac:.2f}",
                    f"{row.reward_model_share:.0%}",
                ]
                for row in speed.itertuples()
            ),
        ),
    ]
    if success is not None:
        lines += [
            "",
            f"## Success at equal steps ({args.success_steps} steps, warm-up {args.warmup}, {args.maze}, "
            f"seeds {args.seeds}; {args.eval_episodes} evaluation episodes every {args.eval_every} steps)",
            "",
            markdown_table(
                ["method", "final success (mean ± sd)", "final episodic reward (mean ± sd)"]
                + ["success over evaluations"],
                (
                    [row.method, f"{row.final_success_mean:.2f} ± {row.final_success_sd:.2f}"]
                    + [
                        f"{row.final_reward_mean:.2f} ± {row.final_reward_sd:.2f}",
                        f"{row.success_over_evaluations:.2f}",
                    ]
                    for row in success.itertuples()
                ),
            ),
        ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maze", default="umaze")
    parser.add_argument("--warmup", type=int, default=1000, help="SAC warm-up (Table 2: 10000)")
    parser.add_argument("--speed-steps", type=int, default=3000)
    parser.add_argument("--success-steps", type=int, default=6000, help="0 skips the success part")
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--eval-every", type=int, default=2000)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--out", type=Path, default=REPORT, help="the report to write")
    args = parser.parse_args()
    torch.set_num_threads(1)
    started = time.perf_counter()
    speed = measure_speed(args.maze, args.warmup, args.speed_steps)
    print(speed.to_string(index=False), flush=True)
    success = None
    if args.success_steps > 0:
        seeds = [int(seed) for seed in args.seeds.split(",")]
        success, _ = measure_success(
            args.maze, args.success_steps, args.warmup, seeds, args.eval_every, args.eval_episodes
        )
        print(success.to_string(index=False))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(markdown(speed, success, args, time.perf_counter() - started))
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
