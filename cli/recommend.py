"""`sepsis-rl recommend`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, echo_summary, guarded
from pipelines.artifacts import DEFAULT_RUN, RunFolder
from pipelines.recommend import RecommendConfig, run_recommend
from sepsis_rl.config import build_config


@guarded
def recommend(
    policy: Annotated[
        Optional[Path], typer.Option("--policy", help="Policy folder from train-policy.")
    ] = None,
    input_file: Annotated[
        Optional[Path], typer.Option("--input", help="New patients' cohort (.csv or .parquet).")
    ] = None,
    input_format: Annotated[
        Optional[str], typer.Option("--format", help="Layout of --input: hourly (default) or mimictable.")
    ] = None,
    column_map: Annotated[
        Optional[Path], typer.Option("--columns", help='TOML map `design_name = "your column"`.')
    ] = None,
    out: Annotated[
        Optional[Path], typer.Option("--out", help="Recommendations file, .csv or .parquet.")
    ] = None,
    run: RunOption = DEFAULT_RUN,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Recommend doses for new patients with a trained policy and the run's fitted transform.

    Writes per stay and 4-hour step the recommended action, its IV-fluid and vasopressor doses and the physician's.
    """
    settings = build_config(
        RecommendConfig,
        config,
        section="recommend",
        policy=policy,
        input=input_file,
        format=input_format,
        columns=column_map,
        out=out,
        device=device,
    )
    echo_summary(run_recommend(settings, RunFolder(run), quiet=quiet))
