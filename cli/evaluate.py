"""`sepsis-rl evaluate`."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from cli.common import ConfigOption, DeviceOption, QuietOption, RunOption, SeedOption, echo_summary, guarded
from pipelines.artifacts import DEFAULT_RUN, RunFolder
from pipelines.evaluate import EvaluateConfig, run_evaluate
from sepsis_rl.config import build_config, read_toml
from sepsis_rl.errors import UserInputError


@guarded
def evaluate(
    policy: Annotated[
        Optional[list[str]],
        typer.Option("--policy", help="Policy folder, name under DIR/policies, or a glob (repeatable)."),
    ] = None,
    name: Annotated[
        Optional[str], typer.Option("--name", help="Report folder DIR/eval/NAME (default: default).")
    ] = None,
    wdr: Annotated[
        Optional[bool],
        typer.Option("--wdr/--no-wdr", help="WDR, DR and DM with a Q-model (default), or only WIS."),
    ] = None,
    eval_reward: Annotated[
        Optional[str],
        typer.Option("--eval-reward", help="Real reward of every value: terminal (default) or hand."),
    ] = None,
    q_model: Annotated[
        Optional[str],
        typer.Option("--q-model", help="Q-hat of WDR: fqe (default, FQE on train) or own (the policy's Q)."),
    ] = None,
    policy_form: Annotated[
        Optional[str],
        typer.Option(
            "--policy-form", help="Form evaluated and rolled out: mixture (default), greedy or softmax."
        ),
    ] = None,
    temperature: Annotated[
        Optional[float],
        typer.Option("--temperature", help="softmax form: softmax(Q / temperature) (default 1)."),
    ] = None,
    mixture_eps: Annotated[
        Optional[float],
        typer.Option("--mixture-eps", help="mixture form: (1 - eps) greedy + eps pi_b (default 0.5)."),
    ] = None,
    knn_k: Annotated[
        Optional[str],
        typer.Option(
            "--knn-k",
            help="Neighbours of the KNN physician: auto (default, by val log-likelihood) or a number (the paper: 300).",
        ),
    ] = None,
    clip_stays: Annotated[
        Optional[bool],
        typer.Option(
            "--clip-stays/--no-clip-stays",
            help="Clip each stay's estimate to [-15, 15] (the paper's code; default off).",
        ),
    ] = None,
    protocol: Annotated[
        Optional[str],
        typer.Option(
            "--protocol",
            help="ours (default), or paper: add the paper's WDR (own Q, learned reward, clipped).",
        ),
    ] = None,
    mortality_map: Annotated[
        Optional[str],
        typer.Option(
            "--mortality-map",
            help="Value -> mortality: linear (default), logistic, or bins (the paper's 30 bins).",
        ),
    ] = None,
    small_ess_fraction: Annotated[
        Optional[float],
        typer.Option(
            "--small-ess-fraction",
            help="'Cannot tell' below this ESS share of the test stays (default 0.05).",
        ),
    ] = None,
    ground_truth: Annotated[
        Optional[bool],
        typer.Option("--ground-truth", help="True mortality by simulator rollout (simulated data only)."),
    ] = None,
    bootstrap: Annotated[
        Optional[int], typer.Option("--bootstrap", help="Patient-level bootstrap resamples (default 1000).")
    ] = None,
    run: RunOption = DEFAULT_RUN,
    seed: SeedOption = None,
    device: DeviceOption = None,
    config: ConfigOption = None,
    quiet: QuietOption = False,
) -> None:
    """Evaluate policies off-policy (WDR, DR, DM, WIS) against a KNN physician policy, with mortality and action plots.

    Writes DIR/eval/NAME/report.md, report.json, steps.parquet and figures/*.png.
    """
    settings = build_config(
        EvaluateConfig,
        config,
        section="evaluate",
        policies=policy or None,
        name=name,
        wdr=wdr,
        eval_reward=eval_reward,
        q_model=q_model,
        policy_form=policy_form,
        temperature=temperature,
        mixture_eps=mixture_eps,
        clip_stays=clip_stays,
        protocol=protocol,
        mortality_map=mortality_map,
        small_ess_fraction=small_ess_fraction,
        ground_truth=ground_truth,
        bootstrap=bootstrap,
        seed=seed,
        device=device,
        behaviour=_behaviour_with_k(knn_k, config),
    )
    echo_summary(run_evaluate(settings, RunFolder(run), quiet=quiet))


def _behaviour_with_k(knn_k: str | None, config_file) -> dict | None:
    """`--knn-k` over the config file's `[evaluate.behaviour]` table (the flag replaces only k)."""
    if knn_k is None:
        return None
    if knn_k != "auto" and not (knn_k.isdigit() and int(knn_k) > 0):
        raise UserInputError(f"--knn-k: must be auto or a whole number >= 1, got {knn_k!r}")
    table = read_toml(config_file).get("evaluate", {}).get("behaviour", {}) if config_file else {}
    return {**table, "n_neighbors": knn_k if knn_k == "auto" else int(knn_k)}
