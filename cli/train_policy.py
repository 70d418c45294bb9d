"""`sepsis-rl train-policy`."""

from __future__ import annotations

from pathlib import Path

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, SeedOption, guarded, not_implemented
from pipelines.artifacts import DEFAULT_RUN


@guarded
def train_policy(
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Learn a treatment policy offline (d3qn-ec, d3qn, cql, bcq, fqi-rf, tabular-q, bc)."""
    not_implemented("train-policy")
