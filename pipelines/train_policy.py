"""Stage `train-policy`: a trajectory table -> DIR/policies/<algo>-<reward>-s<seed>/ per seed.

Each policy folder holds `weights.pt` + `config.json` (written by `policy.save`, read back by
`sepsis_rl.policy.load_policy`), `training.json` (reward, seed, state columns, data), and the
training curve as `curve.csv` + `curve.png`. Several seeds of a gradient algorithm train as one
stacked model in one process; fqi-rf and tabular-q fit the seeds one after the other. Checkpoints go
to DIR/policies/.checkpoints/ (one per stack, or per seed); `--resume` continues from the latest one
and ends with the same weights as an uninterrupted run.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable, Literal

import pandas as pd
import pyarrow.parquet
import pydantic
import torch

from pipelines.artifacts import RunFolder, atomic_path, record_stage, save_figure, write_json, write_table
from pipelines.progress import progress_bar
from sepsis_rl.config import StrictConfig, format_validation_error
from sepsis_rl.errors import UserInputError
from sepsis_rl.features.transform import N_ACTIONS, CohortTransform
from sepsis_rl.policy import ALGORITHMS, reward_column, transitions_from_table
from sepsis_rl.policy.trainer import GradientLearner
from sepsis_rl.runtime import resolve_device, seed_everything

AlgoName = Literal["d3qn-ec", "d3qn", "cql", "bcq", "fqi-rf", "tabular-q", "bc"]
RewardName = Literal["terminal", "hand", "preference", "ircr", "rrd-biased", "rrd-unbiased", "uniform"]
LENGTH_FIELDS = ("steps", "iterations")  # what --steps sets: gradient steps, fqi-rf's iterations


class TrainPolicyConfig(StrictConfig):
    algo: AlgoName = "d3qn-ec"  # the learner; d3qn-ec is the paper's
    reward: RewardName = "preference"  # the reward column `reward_<name>` to learn from
    seeds: list[pydantic.NonNegativeInt] = pydantic.Field(default=[0], min_length=1)  # one policy per seed
    steps: int | None = pydantic.Field(None, gt=0)  # gradient steps (or fqi iterations); None: the algo's default
    device: str = "auto"  # auto, cpu, cuda or cuda:N
    compile: Literal["auto", "on", "off"] | None = None  # gradient learners' torch.compile; None: algo_config's (auto)
    resume: bool = False  # continue from DIR/policies/.checkpoints/ when a checkpoint is there
    data: Path | None = None  # trajectory table to train on; None: DIR/data/relabelled/train.parquet (or DIR/data/train.parquet)
    algo_config: dict[str, Any] = {}  # the algorithm's own settings (e.g. mu, cql_alpha, n_trees), by name

    @pydantic.field_validator("seeds")
    @classmethod
    def _distinct(cls, seeds: list[int]) -> list[int]:
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds must be distinct, got {seeds}")
        return seeds


def policy_name(algo: str, reward: str, seed: int) -> str:
    return f"{algo}-{reward}-s{seed}"


def run_train_policy(config: TrainPolicyConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    """Read the table, fit every seed (stacked where the algorithm allows), write the policy folders."""
    torch.set_num_threads(1)  # these networks are small: one thread is as fast as two
    device = resolve_device(config.device)
    seed_everything(config.seeds[0])
    data_path = _training_table(config, run)
    frame = pd.read_parquet(data_path)
    state_columns = (CohortTransform.from_dict(json.loads(run.transform.read_text())).state_columns
                     if run.transform.is_file() else [column for column in frame.columns if column.startswith("s_")])
    if not state_columns:
        raise UserInputError(f"{data_path}: no state columns (s_*); is it a trajectory table from preprocess?")
    transitions = transitions_from_table(frame, state_columns, config.reward, N_ACTIONS, source=str(data_path))
    cls = ALGORITHMS[config.algo]
    algo_config = _algo_config(cls, config)
    started = time.perf_counter()
    step = ""
    if issubclass(cls, GradientLearner):
        policies, compiled = _fit_stacked(cls, algo_config, config, run, transitions, device, quiet)
        step = ", compiled step" if compiled else ", eager step"
    else:
        policies = _fit_each_seed(cls, algo_config, config, run, transitions, quiet)
    seconds = time.perf_counter() - started
    outputs = [_write_policy(policy, config, run, state_columns, data_path) for policy in policies]
    record_stage(run, "train-policy", config, config.seeds[0], inputs=[data_path], outputs=outputs)
    last = {policy.seed: policy.curve_[-1] for policy in policies}
    return {
        "algorithm": config.algo, "reward": f"{config.reward} ({reward_column(config.reward)})",
        "transitions": len(transitions), "seeds": ",".join(map(str, config.seeds)),
        "training time": f"{seconds:.1f} s on {device}{step}",
        **{f"seed {seed} final": ", ".join(f"{name} {value:.4g}" for name, value in row.items()
                                          if name not in ("step", "seed")) for seed, row in last.items()},
        "written": ", ".join(str(path) for path in outputs),
    }


def _algo_config(cls: type, config: TrainPolicyConfig) -> StrictConfig:
    """The algorithm's config from `algo_config`, with --steps as its steps (fqi-rf: iterations) and
    --compile as its compile (gradient learners; the others have no compiled step)."""
    values = dict(config.algo_config)
    fields = cls.config_class.model_fields
    if config.steps is not None:
        values.update({key: config.steps for key in LENGTH_FIELDS if key in fields})
    if config.compile is not None and "compile" in fields:
        values["compile"] = config.compile
    try:
        return cls.config_class.model_validate(values)
    except pydantic.ValidationError as error:
        raise UserInputError(format_validation_error(error, f"algo_config of {config.algo}")) from None


def _training_table(config: TrainPolicyConfig, run: RunFolder) -> Path:
    """--data, else the relabelled table when it has the reward column, else (terminal, hand) data/train."""
    if config.data is not None:
        if not config.data.is_file():
            raise UserInputError(f"--data {config.data}: not found")
        return config.data
    column = reward_column(config.reward)
    relabelled = run.split("train", relabelled=True)
    if relabelled.is_file() and column in pyarrow.parquet.read_schema(relabelled).names:
        return relabelled
    if config.reward in ("terminal", "hand"):
        return run.require(run.split("train"), "preprocess")
    if relabelled.is_file():
        raise UserInputError(f"--reward {config.reward}: {relabelled} has no column {column}; "
                             f"run `sepsis-rl relabel --run {run.root}` for that reward first")
    return run.require(relabelled, "relabel")


def _fit_stacked(cls, algo_config, config: TrainPolicyConfig, run: RunFolder, transitions, device, quiet):
    resume_from, save_checkpoint = _checkpoint(algo_config, config, run, config.seeds, device)
    learner = cls(algo_config, seeds=config.seeds, device=device)
    with progress_bar(f"train {config.algo}", total=algo_config.steps, quiet=quiet) as progress:
        learner.fit(transitions, N_ACTIONS, progress=progress, on_checkpoint=save_checkpoint, resume_from=resume_from)
    return learner.split(), learner.compiled_


def _fit_each_seed(cls, algo_config, config: TrainPolicyConfig, run: RunFolder, transitions, quiet):
    # every seed's checkpoint is read (and refused) before the first fit
    checkpoints = [_checkpoint(algo_config, config, run, [seed], "cpu") for seed in config.seeds]
    policies = []
    for seed, (resume_from, save_checkpoint) in zip(config.seeds, checkpoints):
        with progress_bar(f"{config.algo} seed {seed}", total=1, quiet=quiet) as progress:  # fit sets the total
            policies.append(cls(algo_config, seeds=[seed]).fit(transitions, N_ACTIONS, progress=progress,
                                                               on_checkpoint=save_checkpoint, resume_from=resume_from))
    return policies


def _checkpoint(algo_config, config: TrainPolicyConfig, run: RunFolder, seeds: list[int], device
                ) -> tuple[dict[str, Any] | None, Callable[[dict[str, Any]], None]]:
    """The checkpoint of these seeds: the state to resume from (None: start afresh) and the function
    that saves a state there, atomically, with the settings a resume must share."""
    checkpoint = run.policies / ".checkpoints" / f"{config.algo}-{config.reward}-s{'-'.join(map(str, seeds))}.pt"
    settings = _resumable(algo_config)
    resume_from = None
    if config.resume and checkpoint.is_file():
        resume_from = torch.load(checkpoint, map_location=device, weights_only=True)
        if resume_from.get("config") != settings:
            raise UserInputError(f"--resume: {checkpoint} was written with other settings; "
                                 "rerun without --resume to start again")
        asked = next((getattr(algo_config, key) for key in LENGTH_FIELDS if hasattr(algo_config, key)), None)
        if asked is not None and resume_from["step"] >= asked:  # what its last step learned is not in it
            raise UserInputError(f"--resume: {checkpoint} is after step {resume_from['step']}; ask for more "
                                 f"--steps than {asked}, or rerun without --resume to start again")

    def save_checkpoint(state: dict[str, Any]) -> None:
        with atomic_path(checkpoint) as temporary:
            torch.save({**state, "config": settings}, temporary)

    return resume_from, save_checkpoint


def _resumable(algo_config) -> dict[str, Any]:
    """The settings a checkpoint must share with the run that resumes it: all but the run's length
    (more steps or iterations may be asked) and compile (a speed choice; the numbers agree to rounding)."""
    return algo_config.model_dump(mode="json", exclude={*LENGTH_FIELDS, "compile"})


def _write_policy(policy, config: TrainPolicyConfig, run: RunFolder, state_columns: list[str], data_path: Path) -> Path:
    folder = run.policies / policy_name(config.algo, config.reward, policy.seed)
    policy.save(folder)
    write_json(folder / "training.json", {
        "algo": config.algo, "reward": config.reward, "reward_column": reward_column(config.reward),
        "seed": policy.seed, "state_columns": state_columns, "data": str(data_path),
    })
    curve = pd.DataFrame(policy.curve_)
    write_table(folder / "curve.csv", curve)
    save_figure(folder / "curve.png", _curve_figure(curve, policy_name(config.algo, config.reward, policy.seed)))
    return folder


def _curve_figure(curve: pd.DataFrame, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = [column for column in curve.columns if column not in ("step", "seed")]
    figure, axes = plt.subplots(1, len(metrics), figsize=(4.5 * len(metrics), 3.2), squeeze=False)
    for axis, metric in zip(axes[0], metrics):
        axis.plot(curve["step"], curve[metric], marker="." if len(curve) < 20 else None)
        axis.set_xlabel("step")
        axis.set_ylabel(metric)
        axis.grid(alpha=0.3)
    figure.suptitle(title)
    return figure
