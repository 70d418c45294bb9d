"""Stage `fit-reward`: DIR/data/{train,val}.parquet -> DIR/reward/<method>/ (model.pt, config.json,
metrics.csv, metrics.json, training_curve.png). A checkpoint after each validation goes to
DIR/reward/.checkpoints/<method>.pt; `--resume` continues from it and ends with the same model as
an uninterrupted run.

The episodic return R_ep of a stay is its terminal reward (`terminal`) or the sum of its
hand-designed rewards clipped to [-15, 15] (`hand-sum`). With `noise` n > 0 the training returns
get xi ~ Uniform(-n, n) each and are rescaled to [-15, 15] (Table 1); val and test stay clean. The
relabel stage recomputes the same returns from the saved config (both in sepsis_rl/data/episodic.py)
and reads the model back with pipelines/run/reward_models.py.

The weights kept are those of the best validation step: for the preference model on
`selection_metric` (unweighted log-loss or macro-F1 of the trajectory label on whole val stays,
which a constant predictor cannot win), for RRD on its val loss. metrics.json compares the
preference model on val with the constant baselines (sepsis_rl/reward/metrics.py); when it does not
beat them on log-loss or macro-F1 the stage warns: its eq. 11 reward is then mostly noise.
"""

from __future__ import annotations

import warnings
from typing import Any

import pandas as pd
import torch

from pipelines.run.artifacts import (
    RunFolder,
    checkpoint,
    file_sha256,
    record_stage,
    save_figure,
    write_json,
    write_table,
)
from pipelines.run.progress import progress_bar
from pipelines.run.provenance import data_record
from pipelines.stages.config import FitRewardConfig
from sepsis_rl.actions import N_ACTIONS
from sepsis_rl.data.episodic import episodic_column, episodic_return, training_return
from sepsis_rl.data.table import read_trajectories, require_state_columns
from sepsis_rl.data.views import trajectory_batch
from sepsis_rl.reward.config import SELECTION
from sepsis_rl.reward.metrics import label_metrics
from sepsis_rl.reward.preference import PreferenceRewardModel
from sepsis_rl.reward.rrd import RRDRewardModel
from sepsis_rl.runtime import resolve_device, save_tensors, seed_everything


def build_model(config: FitRewardConfig, device: torch.device) -> PreferenceRewardModel | RRDRewardModel:
    if config.method == "preference":
        return PreferenceRewardModel(config.reward_model_config(), N_ACTIONS, discrete=True, device=device)
    return RRDRewardModel(
        config.reward_model_config(),
        N_ACTIONS,
        discrete=True,
        unbiased=config.method == "rrd-unbiased",
        device=device,
    )


# ---- the stage -----------------------------------------------------------------------------------
def run_fit_reward(config: FitRewardConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    """Fit the chosen reward model on train, validate and stop early on val, write DIR/reward/<method>/."""
    seed_everything(config.seed)
    device = resolve_device(config.device)
    if device.type == "cpu":
        torch.set_num_threads(
            1
        )  # these models are small: more threads only contend (and far worse under load)
    train_path = run.require(run.split("train"), "preprocess")
    val_path = run.require(run.split("val"), "preprocess")
    train_table, val_table = (
        read_trajectories(path, [episodic_column(config.episodic)]) for path in (train_path, val_path)
    )
    require_state_columns([val_table], train_table.state_columns, train_table.source)
    train, val = trajectory_batch(train_table), trajectory_batch(val_table)
    train_return = training_return(train_table.frame, config.episodic, config.noise, config.seed)
    val_return = episodic_return(val_table.frame, config.episodic)

    folder = run.reward / config.method
    if (folder / "model.pt").is_file():
        warnings.warn(f"fit-reward: replaces the reward model in {folder}", UserWarning, stacklevel=2)
    model = build_model(config, device)
    # a checkpoint after each validation; one of other settings or other data is refused
    settings = {
        **config.model_dump(mode="json", exclude={"device", "resume"}),
        "inputs": [file_sha256(train_path), file_sha256(val_path)],
    }
    resume_from, save_checkpoint = checkpoint(
        run.reward / ".checkpoints" / f"{config.method}.pt", settings, config.resume, device
    )
    with progress_bar(f"fit-reward {config.method}", total=config.steps, quiet=quiet) as progress:
        model.fit(
            train,
            train_return,
            val=(val, val_return),
            progress=progress,
            on_checkpoint=save_checkpoint,
            resume_from=resume_from,
        )

    history = pd.DataFrame(model.history_)
    selected = SELECTION[config.selection_metric][0] if config.method == "preference" else "val_loss"
    summary: dict[str, Any] = {
        "method": config.method,
        "train_stays": train.n_trajectories,
        "val_stays": val.n_trajectories,
        "steps_run": int(history["step"].iloc[-1]),
        "selection_metric": selected,
        "best_step": model.best_step_,  # the weights kept
    }
    if config.method == "preference":
        summary.update(
            label_metrics(
                model.labels(val_return), model.predict_trajectory_proba(val), model.labels(train_return)
            )
        )
    else:
        summary["best_val_loss"] = float(history.loc[history["step"] == model.best_step_, "val_loss"].iloc[0])
    weights_path = folder / "model.pt"
    save_tensors(model.state_dict(), weights_path)
    outputs = [
        weights_path,
        write_json(
            folder / "config.json",
            {**config.model_dump(mode="json", exclude={"resume"}), "trained_on": data_record(run)},
        ),
        write_table(folder / "metrics.csv", history),
        write_json(folder / "metrics.json", summary),
        save_figure(folder / "training_curve.png", training_curve(history, config.method, model.best_step_)),
    ]
    record_stage(run, "fit-reward", config, config.seed, inputs=[train_path, val_path], outputs=outputs)
    if config.method == "preference":
        warn_unless_beats_majority(summary)
    shown = {key: round(value, 4) if isinstance(value, float) else value for key, value in summary.items()}
    return {**shown, "written": str(folder)}


def warn_unless_beats_majority(metrics: dict[str, Any]) -> None:
    """A warning (one `warning:` line in the CLI) when the model is no better on val than the
    constant baselines in log-loss or in macro-F1."""
    failed = [
        f"{name} {metrics[f'val_{key}']:.4f} vs {metrics[f'majority_{key}']:.4f}"
        for name, key in (("log-loss", "log_loss"), ("macro-F1", "macro_f1"))
        if not metrics[f"beats_majority_{key}"]
    ]
    if failed:
        warnings.warn(
            f"fit-reward: the preference model does not beat the majority baseline on val "
            f"({'; '.join(failed)}): its eq. 11 reward is close to noise",
            UserWarning,
            stacklevel=2,
        )


def training_curve(history: pd.DataFrame, method: str, best_step: int):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6, 3.5))
    axis.plot(history["step"], history["train_loss"], label="train (sampled prefixes)")
    axis.plot(history["step"], history["val_loss"], label="val (whole stays)")
    if method == "preference":
        axis.plot(history["step"], history["val_log_loss"], label="val log-loss, unweighted")
    axis.axvline(best_step, color="grey", linestyle=":", label="weights kept")
    axis.set_xlabel("gradient step")
    axis.set_ylabel("loss (eq. 10)" if method == "preference" else "RRD loss")
    axis.set_title(f"fit-reward {method}")
    axis.legend()
    return figure
