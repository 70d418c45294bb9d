"""`sepsis-rl evaluate`."""

from __future__ import annotations

from pathlib import Path

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, SeedOption, guarded, not_implemented
from pipelines.artifacts import DEFAULT_RUN


@guarded
def evaluate(
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Evaluate policies off-policy (WDR, WIS) against a KNN physician policy, with mortality and action plots."""
    not_implemented("evaluate")
