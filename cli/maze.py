"""`sepsis-rl maze`."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, SeedOption, echo_summary, guarded
from pipelines.artifacts import DEFAULT_RUN, RunFolder
from pipelines.maze import MazeConfig, run_maze
from sepsis_rl.config import build_config


@guarded
def maze(
    method: Annotated[
        Optional[str],
        typer.Option(
            "--method",
            help="preference (default), sac, sac-dense, ircr, rrd-biased, rrd-unbiased; comma-separated or `all`.",
        ),
    ] = None,
    maze: Annotated[
        Optional[str], typer.Option("--maze", help="PointMaze map: medium (default), umaze, open, large.")
    ] = None,
    steps: Annotated[
        Optional[int], typer.Option("--steps", help="Environment steps per run (default 100000).")
    ] = None,
    seeds: Annotated[
        Optional[str],
        typer.Option("--seeds", help="Comma-separated seeds, one run each (default 0,1,2,3,4)."),
    ] = None,
    eval_every: Annotated[
        Optional[int], typer.Option("--eval-every", help="Steps between evaluations (default 5000).")
    ] = None,
    reward_noise: Annotated[
        Optional[float],
        typer.Option("--reward-noise", help="n of R_ep + U(-n, n) on training episodes (default 0)."),
    ] = None,
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """PointMaze with episodic reward: SAC online with the preference reward and the baselines.

    Writes DIR/maze/<method>/ (curves.csv, runs.csv, figure.png, summary.md, actor weights).
    `--seed N` is short for `--seeds N`.
    """
    settings = build_config(
        MazeConfig,
        config,
        section="maze",
        methods=method,
        maze=maze,
        steps=steps,
        seeds=seeds if seeds is not None else seed,
        eval_every=eval_every,
        reward_noise=reward_noise,
        device=device,
    )
    echo_summary(run_maze(settings, RunFolder(run), quiet=quiet))
