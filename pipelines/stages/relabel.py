"""Stage `relabel`: DIR/data/{train,val,test}.parquet + DIR/reward/<method>/ ->
DIR/data/relabelled/{train,val,test}.parquet, the original columns plus, per step:

- `episodic_return`: the stay's R_ep as the reward models saw it (noised on train when fit so),
- `preference_label`: 0 good, 1 neutral, 2 bad (eqs. 6-7, against train's trajectory space),
- `reward_preference` (eq. 11), `reward_rrd_biased`, `reward_rrd_unbiased`: for the methods fitted,
- `reward_preference_norm`: eq. 11 divided by the stay's number of steps T, a deliberate deviation
  from the paper: under eq. 11 a stay's summed reward grows with T, divided by T it is
  R_ep * P_traj(y | tau) (eq. 8) and lies in [-|R_ep|, |R_ep|] whatever the length,
- `reward_ircr` (normalised R_ep on every step) and `reward_uniform` (R_ep / T).

R_ep's definition, noise and seed come from the fitted models' config.json (they must agree).
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np
import torch

from pipelines.run.artifacts import SPLITS, RunFolder, record_stage, write_parquet
from pipelines.run.progress import progress_bar
from pipelines.run.provenance import require_trained_on
from pipelines.run.reward_models import load_reward_model
from pipelines.stages.config import FitRewardConfig, RelabelConfig
from sepsis_rl.data.episodic import episodic_column, episodic_return, training_return
from sepsis_rl.data.table import read_trajectories, require_state_columns
from sepsis_rl.data.views import trajectory_batch
from sepsis_rl.errors import UserInputError
from sepsis_rl.reward.config import REWARD_METHODS
from sepsis_rl.reward.ircr import ircr_rewards, uniform_rewards
from sepsis_rl.reward.labels import preference_labels
from sepsis_rl.reward.preference import length_normalised
from sepsis_rl.runtime import resolve_device


def fitted_configs(run: RunFolder) -> dict[str, FitRewardConfig]:
    """The config of every fitted method; each must have learnt from the run's current data (a model
    of other states would relabel with noise), and their R_ep settings (episodic, noise, seed) agree."""
    configs = {}
    for method in REWARD_METHODS:
        config_path = run.reward / method / "config.json"
        if (run.reward / method / "model.pt").is_file() and config_path.is_file():
            saved = json.loads(config_path.read_text())
            require_trained_on(
                f"{run.reward / method}",
                saved.pop("trained_on", None),
                run,
                f"refit it with `sepsis-rl fit-reward --method {method} --run {run.root}`",
            )
            configs[method] = FitRewardConfig(**saved)
    if not configs:
        raise UserInputError(
            f"{run.reward}: no fitted reward model; run `sepsis-rl fit-reward --run {run.root}` first"
        )
    settings = {method: (c.episodic, c.noise, c.seed) for method, c in configs.items()}
    if len(set(settings.values())) > 1:
        described = "; ".join(f"{m}: episodic {e}, noise {n}, seed {s}" for m, (e, n, s) in settings.items())
        raise UserInputError(
            f"{run.reward}: fitted models saw different episodic returns ({described}); "
            f"refit them with the same --episodic, --noise and --seed"
        )
    return configs


def run_relabel(config: RelabelConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    """Relabel every split with every fitted model, IRCR and R_ep / T; write DIR/data/relabelled/."""
    device = resolve_device(config.device)
    if device.type == "cpu":
        torch.set_num_threads(
            1
        )  # these models are small: more threads only contend (and far worse under load)
    configs = fitted_configs(run)
    reference = configs.get("preference", next(iter(configs.values())))  # its eta1/eta2 give the labels
    models = {method: load_reward_model(run.reward / method, device) for method in configs}
    paths = {name: run.require(run.split(name), "preprocess") for name in SPLITS}
    tables = {
        name: read_trajectories(path, [episodic_column(reference.episodic)]) for name, path in paths.items()
    }
    states = tables["train"].state_columns
    require_state_columns([tables["val"], tables["test"]], states, tables["train"].source)
    for method, model in models.items():
        if model.state_dim_ != len(states):
            raise UserInputError(
                f"{run.reward / method}: fitted on {model.state_dim_} state columns, "
                f"{paths['train']} has {len(states)}; rerun `sepsis-rl fit-reward --method {method}`"
            )
    returns = {name: episodic_return(table.frame, reference.episodic) for name, table in tables.items()}
    returns["train"] = training_return(
        tables["train"].frame, reference.episodic, reference.noise, reference.seed
    )
    low, high = float(returns["train"].min()), float(returns["train"].max())  # train's trajectory space

    outputs, transitions, model_seconds, done = [], 0, 0.0, 0
    with progress_bar("relabel", total=len(SPLITS) * len(models), quiet=quiet) as progress:
        for name, table in tables.items():
            frame, batch = table.frame, trajectory_batch(table)
            stay_return = returns[name]
            columns = {
                "episodic_return": np.repeat(stay_return, batch.lengths),
                "preference_label": np.repeat(
                    preference_labels(stay_return, reference.eta1, reference.eta2, low, high), batch.lengths
                ),
            }
            for method, model in models.items():
                started = time.perf_counter()
                per_step = (
                    model.relabel(batch, stay_return) if method == "preference" else model.predict(batch)
                )
                model_seconds += time.perf_counter() - started
                columns[f"reward_{method.replace('-', '_')}"] = batch.flatten(per_step)
                if method == "preference":
                    columns["reward_preference_norm"] = batch.flatten(
                        length_normalised(per_step, batch.lengths)
                    )
                done += 1
                progress(done)
            columns["reward_ircr"] = batch.flatten(ircr_rewards(batch.lengths, stay_return, low, high))
            columns["reward_uniform"] = batch.flatten(uniform_rewards(batch.lengths, stay_return))
            relabelled = frame.drop(columns=[c for c in columns if c in frame.columns]).assign(**columns)
            outputs.append(write_parquet(run.split(name, relabelled=True), relabelled))
            transitions += len(frame)
    record_stage(
        run,
        "relabel",
        config,
        reference.seed,
        inputs=list(paths.values()) + [run.reward / method / "model.pt" for method in configs],
        outputs=outputs,
    )
    return {
        "methods": ", ".join(configs),
        "episodic": reference.episodic,
        "noise": reference.noise,
        "transitions": transitions,
        "model_transitions_per_second": round(transitions * len(models) / max(model_seconds, 1e-9)),
        "written": str(run.relabelled),
    }
