"""`sepsis-rl cohort`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.common import ConfigOption, QuietOption, RunOption, SeedOption, echo_summary, guarded
from pipelines.artifacts import DEFAULT_RUN, RunFolder
from pipelines.cohort import CohortConfig, run_cohort
from sepsis_rl.config import build_config


@guarded
def cohort(
    patients: Annotated[
        Optional[int], typer.Option("--patients", help="Stays to generate (default 5000).")
    ] = None,
    out: Annotated[
        Optional[Path], typer.Option("--out", help="Output file, .csv or .parquet (default cohort.parquet).")
    ] = None,
    format: Annotated[
        Optional[str], typer.Option("--format", help="hourly (default) or mimictable (4-hour blocs).")
    ] = None,
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Write a synthetic MIMIC-style cohort (hourly or MIMICtable) from the ground-truth simulator.

    The physician treats every stay; same seed, byte-identical file. The run manifest records it.
    """
    settings = build_config(
        CohortConfig, config, section="cohort", patients=patients, out=out, format=format, seed=seed
    )
    echo_summary(run_cohort(settings, RunFolder(run), quiet=quiet))
