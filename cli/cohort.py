"""`sepsis-rl cohort`."""

from __future__ import annotations

from pathlib import Path

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, SeedOption, guarded, not_implemented
from pipelines.artifacts import DEFAULT_RUN


@guarded
def cohort(
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Write a synthetic MIMIC-style cohort (hourly or MIMICtable) from the ground-truth simulator."""
    not_implemented("cohort")
