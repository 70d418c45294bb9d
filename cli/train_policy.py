"""`sepsis-rl train-policy`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, SeedOption, echo_summary, guarded
from pipelines.artifacts import DEFAULT_RUN, RunFolder
from pipelines.train_policy import TrainPolicyConfig, run_train_policy
from sepsis_rl.config import build_config
from sepsis_rl.errors import UserInputError
from sepsis_rl.policy import ALGORITHMS, REWARD_NAMES


@guarded
def train_policy(
    algo: Annotated[
        Optional[str], typer.Option("--algo", help=f"{', '.join(ALGORITHMS)} (default: d3qn-ec).")
    ] = None,
    reward: Annotated[
        Optional[str], typer.Option("--reward", help=f"{', '.join(REWARD_NAMES)} (default: preference).")
    ] = None,
    steps: Annotated[
        Optional[int],
        typer.Option(
            "--steps", help="Gradient steps (fqi-rf: iterations). Default: the algorithm's (70,000)."
        ),
    ] = None,
    seeds: Annotated[
        Optional[str],
        typer.Option("--seeds", help="Comma-separated seeds, one policy each, trained together: 0,1,2."),
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue from the last checkpoint of the same settings.")
    ] = False,
    data: Annotated[
        Optional[Path], typer.Option("--data", help="Trajectory table to train on (default: the run's).")
    ] = None,
    compile: Annotated[
        Optional[str],
        typer.Option(
            "--compile",
            help="auto (default: from 10,000 steps), on or off: torch.compile each gradient step.",
        ),
    ] = None,
    select: Annotated[
        Optional[str],
        typer.Option(
            "--select",
            help="none (default), wis, fqe or wis-fqe: keep each seed's checkpoint with the best estimate on the val split.",
        ),
    ] = None,
    keep_checkpoints: Annotated[
        bool,
        typer.Option(
            "--keep-checkpoints",
            help="Also write each checkpoint's policy to <folder>/checkpoints/step-<n>/.",
        ),
    ] = False,
    name: Annotated[
        Optional[str],
        typer.Option(
            "--name", help="Policy folder stem instead of <algo>-<reward> (folders <name>-s<seed>)."
        ),
    ] = None,
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Learn a treatment policy offline (d3qn-ec, the paper's learner, and baselines).

    Writes DIR/policies/<algo>-<reward>-s<seed>/ (weights.pt, config.json, training.json, curve.csv, curve.png).
    """
    if seeds is not None and seed is not None:
        raise UserInputError("--seed and --seeds: give one of them")
    seed_list = _parse_seeds(seeds) if seeds is not None else [seed] if seed is not None else None
    settings = build_config(
        TrainPolicyConfig,
        config,
        section="train_policy",
        algo=algo,
        reward=reward,
        steps=steps,
        seeds=seed_list,
        resume=resume or None,
        data=data,
        device=device,
        compile=compile,
        select=select,
        keep_checkpoints=keep_checkpoints or None,
        name=name,
    )
    echo_summary(run_train_policy(settings, RunFolder(run), quiet=quiet))


def _parse_seeds(text: str) -> list[int]:
    try:
        return [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise UserInputError(f"--seeds {text!r}: expected comma-separated integers, e.g. 0,1,2") from None
