"""`sepsis-rl maze`."""

from pathlib import Path
from typing import Any

from cli.options import Flag, stage_command
from pipelines.stages.config import MazeConfig


def _seed_is_seeds(values: dict[str, Any], config_file: Path | None) -> dict[str, Any]:
    """`--seed N` is short for `--seeds N`."""
    seed = values.pop("seed", None)
    if seed is not None and values.get("seeds") is None:
        values["seeds"] = [seed]
    return values


maze = stage_command(
    MazeConfig,
    "pipelines.stages.maze:run_maze",
    section="maze",
    flags=[
        Flag("methods", name="--method", parse=str),
        "maze",
        "steps",
        Flag("seeds", parse=str),
        "eval_every",
        "reward_noise",
    ],
    shared=("run", "seed", "device", "config", "quiet"),
    adjust=_seed_is_seeds,
    doc="""PointMaze with episodic reward: SAC online with the preference reward and the baselines.

    Writes DIR/maze/<method>/ (curves.csv, runs.csv, figure.png, summary.md, actor weights).
    `--seed N` is short for `--seeds N`.
    """,
)
