"""`sepsis-rl maze`."""

from cli.options import Flag, seed_as_seeds, stage_command
from pipelines.stages.config import MazeConfig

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
        "workers",
    ],
    shared=("run", "seed", "device", "config", "quiet"),
    adjust=seed_as_seeds,
    doc="""PointMaze with episodic reward: SAC online with the preference reward and the baselines.

    Writes DIR/maze/<method>/ (curves.csv, runs.csv, figure.png, summary.md, actor weights).
    `--seed N` is short for `--seeds N`. Each seed is kept as it finishes: rerun the same
    command to go on after an interruption.
    """,
)
