"""`sepsis-rl demo`."""

from __future__ import annotations

from typing import Annotated

import typer

from cli.common import (
    DEFAULT_RUN,
    FLAG_METAVAR,
    ConfigOption,
    DeviceOption,
    QuietOption,
    RunOption,
    SeedOption,
    echo_summary,
    guarded,
)
from sepsis_rl.config import build_config


@guarded
def demo(
    quick: Annotated[
        bool,
        typer.Option(
            "--quick",
            help="A first look: a small cohort and short training, so noisy numbers (pipelines/configs/demo_quick.toml).",
            metavar=FLAG_METAVAR,
        ),
    ] = False,
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """The whole pipeline on the synthetic cohort, ending in a report.
    preprocess, fit-reward, relabel, train-policy d3qn-ec (preference and hand rewards), evaluate
    with WDR and ground truth.

    Stage settings come from pipelines/configs/demo.toml (demo_quick.toml with --quick), or --config.
    """
    from pipelines.run.artifacts import RunFolder
    from pipelines.studies.demo import DEMO_CONFIG, QUICK_CONFIG, DemoConfig, run_demo

    config_file = config if config is not None else (QUICK_CONFIG if quick else DEMO_CONFIG)
    settings = build_config(DemoConfig, config_file, seed=seed, device=device)
    with RunFolder(run).lock() as folder:  # one writer per run folder
        echo_summary(run_demo(settings, folder, quiet=quiet))
