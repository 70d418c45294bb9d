"""`sepsis-rl relabel`."""

from __future__ import annotations

from pathlib import Path

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, SeedOption, guarded, not_implemented
from pipelines.artifacts import DEFAULT_RUN


@guarded
def relabel(
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Relabel every step's reward with the fitted reward model (eq. 11), IRCR and RRD."""
    not_implemented("relabel")
