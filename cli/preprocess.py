"""`sepsis-rl preprocess`."""

from __future__ import annotations

from pathlib import Path

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, SeedOption, guarded, not_implemented
from pipelines.artifacts import DEFAULT_RUN


@guarded
def preprocess(
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Turn a MIMIC-style cohort (hourly or MIMICtable) into 4-hour trajectories, rewards and splits."""
    not_implemented("preprocess")
