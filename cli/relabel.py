"""`sepsis-rl relabel`."""

from __future__ import annotations

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, SeedOption, echo_summary, guarded
from pipelines.artifacts import DEFAULT_RUN, RunFolder
from pipelines.relabel import RelabelConfig, run_relabel
from sepsis_rl.config import build_config


@guarded
def relabel(
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Write DIR/data/relabelled/{train,val,test}.parquet: every step's reward from each fitted
    model (eq. 11 for the preference model, also divided by the stay's length T, RRD), IRCR and
    R_ep / T, plus the preference labels.
    R_ep, its noise and seed are those the models were fitted with; --seed is not used."""
    settings = build_config(RelabelConfig, config, section="relabel", device=device)
    echo_summary(run_relabel(settings, RunFolder(run), quiet=quiet))
