"""`sepsis-rl fit-reward`."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, SeedOption, echo_summary, guarded
from pipelines.artifacts import DEFAULT_RUN, RunFolder
from pipelines.fit_reward import FitRewardConfig, run_fit_reward
from sepsis_rl.config import build_config


@guarded
def fit_reward(
    method: Annotated[
        Optional[str], typer.Option("--method", help="preference (default), rrd-biased or rrd-unbiased.")
    ] = None,
    episodic: Annotated[
        Optional[str], typer.Option("--episodic", help="R_ep: terminal (default) or hand-sum.")
    ] = None,
    noise: Annotated[
        Optional[float],
        typer.Option(
            "--noise", help="Add Uniform(-n, n) to training R_ep, rescale to [-15, 15] (default 0)."
        ),
    ] = None,
    eta1: Annotated[
        Optional[float], typer.Option("--eta1", help="z below eta1 is bad (default 0.3).")
    ] = None,
    eta2: Annotated[
        Optional[float], typer.Option("--eta2", help="z above eta2 is good (default 0.7).")
    ] = None,
    steps: Annotated[Optional[int], typer.Option("--steps", help="Gradient steps (default 30000).")] = None,
    class_weights: Annotated[
        Optional[str], typer.Option("--class-weights", help="inverse (default) or paper (eq. 9 as printed).")
    ] = None,
    sampling: Annotated[
        Optional[str],
        typer.Option(
            "--sampling",
            help="Training stays drawn by label weight: weighted (default, Algorithm 1) or uniform.",
        ),
    ] = None,
    loss_weights: Annotated[
        Optional[str],
        typer.Option(
            "--loss-weights",
            help="none (default: the minority favoured once, by the sampling) or class (each stay's loss times w(y), eq. 10; with weighted sampling the paper's Algorithm 1, the minority favoured twice).",
        ),
    ] = None,
    selection_metric: Annotated[
        Optional[str],
        typer.Option(
            "--selection-metric",
            help="Val metric whose best step is kept (preference): log-loss (default, unweighted), macro-f1 or weighted-loss (eq. 10, before issue 11).",
        ),
    ] = None,
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Fit the reward model on DIR/data/train.parquet (early stopping on val): the preference
    transformer (eqs. 6-10) or RRD. Writes DIR/reward/<method>/; warns when the preference model
    does not beat the majority baseline on val log-loss or macro-F1."""
    settings = build_config(
        FitRewardConfig,
        config,
        section="fit_reward",
        method=method,
        episodic=episodic,
        noise=noise,
        eta1=eta1,
        eta2=eta2,
        steps=steps,
        class_weights=class_weights,
        sampling=sampling,
        loss_weights=loss_weights,
        selection_metric=selection_metric,
        seed=seed,
        device=device,
    )
    echo_summary(run_fit_reward(settings, RunFolder(run), quiet=quiet))
