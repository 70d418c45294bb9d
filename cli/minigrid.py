"""`sepsis-rl minigrid`."""

from cli.options import Flag, seed_as_seeds, stage_command
from pipelines.stages.config import MiniGridConfig

minigrid = stage_command(
    MiniGridConfig,
    "pipelines.stages.minigrid:run_minigrid",
    section="minigrid",
    flags=[
        Flag("methods", name="--method", parse=str),
        "env",
        "steps",
        Flag("seeds", parse=str),
        "eval_every",
        "workers",
    ],
    shared=("run", "seed", "device", "config", "quiet"),
    adjust=seed_as_seeds,
    doc="""MiniGrid with episodic reward: PPO online with the preference reward and the baselines.

    Writes DIR/minigrid/<env>/<method>/ (curves.csv, runs.csv, figure.png, summary.md, policy weights).
    `--seed N` is short for `--seeds N`. Each seed is kept as it finishes: rerun the same
    command to go on after an interruption.
    """,
)
