"""`sepsis-rl preprocess`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, SeedOption, echo_summary, guarded
from pipelines.artifacts import DEFAULT_RUN, RunFolder
from pipelines.preprocess import PreprocessConfig, run_preprocess
from sepsis_rl.config import build_config


@guarded
def preprocess(
    input_file: Annotated[
        Optional[Path],
        typer.Option(
            "--input", help="Cohort file (.csv or .parquet). Omitted: generate the synthetic cohort."
        ),
    ] = None,
    input_format: Annotated[
        Optional[str], typer.Option("--format", help="Layout of --input: hourly (default) or mimictable.")
    ] = None,
    column_map: Annotated[
        Optional[Path], typer.Option("--columns", help='TOML map `design_name = "your column"`.')
    ] = None,
    outcome: Annotated[
        Optional[str], typer.Option("--outcome", help="died_in_hosp (default) or mortality_90d.")
    ] = None,
    patients: Annotated[
        Optional[int],
        typer.Option("--patients", help="Synthetic stays when --input is omitted (default 5000)."),
    ] = None,
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Turn a MIMIC-style cohort (hourly or MIMICtable) into 4-hour trajectories, rewards and splits.

    Writes DIR/data/{train,val,test}.parquet, transform.json and report.json. Runs on the CPU (--device is not used).
    """
    settings = build_config(
        PreprocessConfig,
        config,
        section="preprocess",
        input=input_file,
        format=input_format,
        columns=column_map,
        outcome=outcome,
        patients=patients,
        seed=seed,
    )
    echo_summary(run_preprocess(settings, RunFolder(run), quiet=quiet))
