"""`sepsis-rl simulate`."""

from __future__ import annotations

import json
from typing import Annotated, Optional

import typer

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, SeedOption, echo_summary, guarded
from pipelines.artifacts import DEFAULT_RUN, RunFolder
from pipelines.cohort import SimulateConfig, run_simulate
from sepsis_rl.config import build_config


@guarded
def simulate(
    policy: Annotated[
        Optional[str],
        typer.Option(
            "--policy", help="physician (default), no-treatment, random, oracle, or a policy folder."
        ),
    ] = None,
    patients: Annotated[
        Optional[int], typer.Option("--patients", help="New simulated patients (default 5000).")
    ] = None,
    gamma: Annotated[
        Optional[float],
        typer.Option("--gamma", help="Discount of the terminal reward in mean_return (default 0.99)."),
    ] = None,
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Closed-loop ground truth: a policy's true mortality on the simulator, as a JSON line.

    A policy folder is read with DIR/data/transform.json (from `sepsis-rl preprocess --run DIR`).
    """
    settings = build_config(
        SimulateConfig,
        config,
        section="simulate",
        policy=policy,
        patients=patients,
        gamma=gamma,
        seed=seed,
        device=device,
    )
    echo_summary(json.dumps(run_simulate(settings, RunFolder(run), quiet=quiet)))
