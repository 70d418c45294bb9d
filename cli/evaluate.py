"""`sepsis-rl evaluate`."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, SeedOption, echo_summary, guarded
from pipelines.artifacts import DEFAULT_RUN, RunFolder
from pipelines.evaluate import EvaluateConfig, run_evaluate
from sepsis_rl.config import build_config


@guarded
def evaluate(
    policy: Annotated[Optional[list[str]], typer.Option("--policy", help="Policy folder, name under DIR/policies, or a glob (repeatable).")] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Report folder DIR/eval/NAME (default: default).")] = None,
    wdr: Annotated[Optional[bool], typer.Option("--wdr/--no-wdr", help="WDR with a Q-model (default), or only WIS.")] = None,
    eval_reward: Annotated[Optional[str], typer.Option("--eval-reward", help="Real reward of every value: terminal (default) or hand.")] = None,
    q_model: Annotated[Optional[str], typer.Option("--q-model", help="Q-hat of WDR: fqe (default, FQE on train) or own (the policy's Q).")] = None,
    temperature: Annotated[Optional[float], typer.Option("--temperature", help="pi_e = softmax(Q / temperature) (default 1).")] = None,
    ground_truth: Annotated[Optional[bool], typer.Option("--ground-truth", help="True mortality by simulator rollout (simulated data only).")] = None,
    bootstrap: Annotated[Optional[int], typer.Option("--bootstrap", help="Patient-level bootstrap resamples (default 1000).")] = None,
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Evaluate policies off-policy (WDR, WIS) against a KNN physician policy, with mortality and action plots.

    Writes DIR/eval/NAME/report.md, report.json, steps.parquet and figures/*.png.
    """
    settings = build_config(EvaluateConfig, config, section="evaluate", policies=policy or None, name=name,
                            wdr=wdr, eval_reward=eval_reward, q_model=q_model, temperature=temperature,
                            ground_truth=ground_truth, bootstrap=bootstrap, seed=seed, device=device)
    echo_summary(run_evaluate(settings, RunFolder(run), quiet=quiet))
