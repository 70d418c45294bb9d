"""Stage `train-policy`: a trajectory table -> DIR/policies/<algo>-<reward>-s<seed>/ per seed.

Each policy folder holds `weights.pt` + `config.json` (written by `policy.save`, read back by
`sepsis_rl.policy.registry.load_policy`), `training.json` (reward, seed, state columns, data), and the
training curve as `curve.csv` + `curve.png`. Several seeds of a gradient algorithm train as one
stacked model in one process; fqi-rf and tabular-q fit the seeds one after the other. Checkpoints go
to DIR/policies/.checkpoints/ (one per stack, or per seed); `--resume` continues from the latest one
and ends with the same weights as an uninterrupted run.

Gradient learners also offer, at each checkpoint (every `checkpoint_every` steps) and at the end:
`--select ESTIMATOR` keeps, per seed, the step whose validation-split estimate is best
(`sepsis_rl/evaluation/selection.py`; the scores go to `selection.csv`, the kept step to
`training.json`), and `--keep-checkpoints` writes each step's policy to
`<folder>/checkpoints/step-<n>/` (for diagnostics along training). `--name` replaces the folder
stem `<algo>-<reward>`, so variants of one algorithm and reward (ablations) live side by side in
one run.
"""

from __future__ import annotations

import dataclasses
import inspect
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import pandas as pd
import pydantic
import torch

from pipelines.run.artifacts import (
    RunFolder,
    checkpoint,
    record_stage,
    save_figure,
    staged_folders,
    write_json,
    write_table,
)
from pipelines.run.behaviour_cache import fit_run_physician
from pipelines.run.cluster_cache import cached_clustering
from pipelines.run.progress import progress_bar
from pipelines.run.provenance import data_record, run_of_table, same_data
from pipelines.stages.config import TrainPolicyConfig
from sepsis_rl.actions import N_ACTIONS
from sepsis_rl.config import StrictConfig, format_validation_error
from sepsis_rl.data.schema import REWARD_MODEL_OF, reward_column
from sepsis_rl.data.table import read_trajectories, require_state_columns
from sepsis_rl.data.views import OUTCOME_REWARD_COLUMN, logged_steps, transitions_from_table
from sepsis_rl.errors import UserInputError
from sepsis_rl.evaluation.config import KNNBehaviourConfig
from sepsis_rl.evaluation.selection import CheckpointScore, ValidationScorer
from sepsis_rl.policy.registry import ALGORITHMS
from sepsis_rl.policy.trainer import GradientLearner
from sepsis_rl.runtime import resolve_device, seed_everything

LENGTH_FIELDS = ("steps", "iterations")  # what --steps sets: gradient steps, fqi-rf's iterations


def policy_name(stem: str, seed: int) -> str:
    return f"{stem}-s{seed}"


def run_train_policy(config: TrainPolicyConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    """Read the table, fit every seed (stacked where the algorithm allows), write the policy folders."""
    torch.set_num_threads(1)  # these networks are small: one thread is as fast as two
    device = resolve_device(config.device)
    seed_everything(config.seeds[0])
    data_path = _training_table(config, run)
    cls = ALGORITHMS[config.algo]
    algo_config = _algo_config(cls, config)
    table = read_trajectories(data_path, [reward_column(config.reward), *_outcome_columns(cls, algo_config)])
    state_columns = table.state_columns
    source = run_of_table(data_path)  # this run, or the run of --data's table
    trained_on = data_record(source) if source is not None else None
    _warn_of_other_data(config, run, trained_on)
    transitions = transitions_from_table(table, config.reward)
    started = time.perf_counter()
    step = ""
    selections: dict[int, list[CheckpointScore]] = {}
    if issubclass(cls, GradientLearner):
        policies, compiled, selections = _fit_stacked(
            cls, algo_config, config, run, transitions, device, quiet, state_columns, trained_on
        )
        step = ", compiled step" if compiled else ", eager step"
    else:
        if config.select != "none" or config.keep_checkpoints:
            raise UserInputError(
                f"--select / --keep-checkpoints: only for the gradient learners, not {config.algo}"
            )
        policies = _fit_each_seed(cls, algo_config, config, run, transitions, quiet, state_columns)
    seconds = time.perf_counter() - started
    outputs = [run.policies / policy_name(config.stem, policy.seed) for policy in policies]
    _warn_of_replaced(outputs)
    # every folder is written in full first, then recorded, then put in place: an interrupted run
    # leaves no policy folder that the manifest does not list
    with staged_folders(outputs, carried=("checkpoints",) if config.keep_checkpoints else ()) as staged:
        for policy, folder in zip(policies, staged):
            _write_policy(
                policy, config, folder, state_columns, data_path, trained_on, selections.get(policy.seed)
            )
        # the steps trained, also where --steps was left to the algorithm's default (status shows them)
        recorded = config.model_copy(update={"steps": _length(algo_config)})
        record_stage(run, "train-policy", recorded, config.seeds[0], inputs=[data_path], outputs=outputs)
    last = {policy.seed: policy.curve_[-1] for policy in policies}
    kept = {seed: _kept(scores) for seed, scores in selections.items()}
    return {
        "algorithm": config.algo,
        "reward": f"{config.reward} ({reward_column(config.reward)})",
        **(
            {"selected on val": ", ".join(f"seed {seed}: step {score.step}" for seed, score in kept.items())}
            if kept
            else {}
        ),
        "transitions": len(transitions),
        "seeds": ",".join(map(str, config.seeds)),
        "training time": f"{seconds:.1f} s on {device}{step}",
        **{
            f"seed {seed} final": ", ".join(
                f"{name} {value:.4g}" for name, value in row.items() if name not in ("step", "seed")
            )
            for seed, row in last.items()
        },
        **{
            f"seed {policy.seed} on val": ", ".join(
                f"{name} {value:.4g}" for name, value in policy.validation_[policy.seed].items()
            )
            for policy in policies
            if getattr(policy, "validation_", None)
        },
        "written": ", ".join(str(path) for path in outputs),
    }


def _warn_of_other_data(config: TrainPolicyConfig, run: RunFolder, trained_on: dict[str, str] | None) -> None:
    """--data from another run's table (or from none): its policies do not evaluate here."""
    if config.data is None or same_data(trained_on, data_record(run)):
        return
    where = (
        f"a table of run {trained_on['run']}, whose data the policies record: evaluate and recommend "
        f"take them with --run {trained_on['run']} only"
        if trained_on is not None
        else "not a table of a run folder (DIR/data/): the policies record no data, and evaluate and "
        "recommend refuse them in a preprocessed run"
    )
    warnings.warn(f"--data {config.data}: {where}", UserWarning, stacklevel=3)


def _warn_of_replaced(folders: list[Path]) -> None:
    """Training under a name that has policies replaces them: say so (once the fit succeeded)."""
    existing = [folder.name for folder in folders if (folder / "weights.pt").is_file()]
    if existing:
        warnings.warn(
            f"train-policy: replaces the existing policy folder(s) {', '.join(existing)} in {folders[0].parent}",
            UserWarning,
            stacklevel=3,
        )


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
        raise format_validation_error(error, f"algo_config of {config.algo}") from None


def _training_table(config: TrainPolicyConfig, run: RunFolder) -> Path:
    """--data, else the relabelled table when it has the reward column, else (terminal, hand)
    data/train. A missing table names the first stage still to run."""
    if config.data is not None:
        if not config.data.is_file():
            problem = "is a directory, not a table" if config.data.is_dir() else "not found"
            raise UserInputError(f"--data {config.data}: {problem}")
        if config.data.suffix.lower() != ".parquet":
            raise UserInputError(
                f"--data {config.data}: not a .parquet file; give a trajectory table of preprocess "
                "or relabel (DIR/data/train.parquet, DIR/data/relabelled/train.parquet)"
            )
        return config.data
    column = reward_column(config.reward)
    table = run.table_with_column("train", column)
    if table is not None:
        return table
    preprocessed = run.require(run.split("train"), "preprocess")
    if config.reward in ("terminal", "hand"):
        return preprocessed
    method = REWARD_MODEL_OF.get(config.reward)
    if method is not None and not (run.reward / method / "model.pt").is_file():
        raise UserInputError(
            f"--reward {config.reward}: no {method} reward model in {run.reward}; run "
            f"`sepsis-rl fit-reward --method {method} --run {run.root}`, then `sepsis-rl relabel --run {run.root}`"
        )
    relabelled = run.split("train", relabelled=True)
    if relabelled.is_file():
        raise UserInputError(
            f"--reward {config.reward}: {relabelled} has no column {column}; "
            f"run `sepsis-rl relabel --run {run.root}` for that reward first"
        )
    return run.require(relabelled, "relabel")


def _fit_stacked(
    cls,
    algo_config,
    config: TrainPolicyConfig,
    run: RunFolder,
    transitions,
    device,
    quiet,
    state_columns: list[str],
    trained_on: dict[str, str] | None,
):
    """Fit the stack; with --select / --keep-checkpoints, score and keep each checkpoint's policies.
    Returns the policies (each seed's selected step, else the last), whether compiled, the scores."""
    resume_from, save_checkpoint = _checkpoint(algo_config, config, run, config.seeds, device)
    scorer = _validation_scorer(config, run, state_columns, device) if config.select != "none" else None
    learner = _learner(cls, algo_config, config.seeds, device, run, state_columns)
    selection = _SelectionState(config.seeds, resume_from)

    def visit(step: int) -> None:
        """Score and keep the policies of this step; not on the test split."""
        for policy in learner.split():
            if config.keep_checkpoints:
                _write_policy(
                    policy,
                    config,
                    run.policies / policy_name(config.stem, policy.seed) / "checkpoints" / f"step-{step}",
                    state_columns,
                    None,
                    trained_on,
                    checkpoint=True,
                )
            if scorer is not None:
                selection.add(policy, scorer.score(policy, step))

    def on_checkpoint(state: dict[str, Any]) -> None:
        visit(state["step"])
        save_checkpoint({**state, "selection": selection.state_dict()})

    title = f"train {config.algo}" + _resumed_from(resume_from)
    with progress_bar(title, total=algo_config.steps, quiet=quiet) as progress:
        learner.fit(
            transitions,
            N_ACTIONS,
            progress=progress,
            on_checkpoint=on_checkpoint,
            resume_from=resume_from,
            **_validation(cls, config, run, state_columns),
        )
    if scorer is None and not config.keep_checkpoints:
        return learner.split(), learner.compiled_, {}
    visit(algo_config.steps)
    policies = learner.split()
    if scorer is None:
        return policies, learner.compiled_, {}
    return [selection.best_policy(policy, scorer) for policy in policies], learner.compiled_, selection.scores


class _SelectionState:
    """Each seed's checkpoint scores and the weights of every scored step (kept in the checkpoint
    file, so a resumed run selects among the steps before the interruption too)."""

    def __init__(self, seeds: list[int], resume_from: dict[str, Any] | None) -> None:
        self.scores: dict[int, list[CheckpointScore]] = {seed: [] for seed in seeds}
        self.weights: dict[int, dict[int, dict[str, torch.Tensor]]] = {seed: {} for seed in seeds}
        if resume_from is not None and "selection" in resume_from:
            saved = resume_from["selection"]
            for seed in seeds:
                self.scores[seed] = [CheckpointScore(**row) for row in saved["scores"][str(seed)]]
                self.weights[seed] = {
                    int(step): weights for step, weights in saved["weights"][str(seed)].items()
                }

    def add(self, policy, score: CheckpointScore) -> None:
        self.scores[policy.seed].append(score)
        self.weights[policy.seed][score.step] = {
            name: tensor.detach().cpu().clone() for name, tensor in policy.weights().items()
        }

    def best_policy(self, policy, scorer: ValidationScorer):
        best = scorer.best(self.scores[policy.seed])
        self.scores[policy.seed] = [
            dataclasses.replace(score, kept=score.step == best.step) for score in self.scores[policy.seed]
        ]
        selected = type(policy).from_weights(
            policy.config,
            policy.seed,
            policy.state_dim_,
            policy.n_actions,
            self.weights[policy.seed][best.step],
            policy.device,
        )
        selected.curve_, selected.validation_ = policy.curve_, policy.validation_
        return selected

    def state_dict(self) -> dict[str, Any]:
        return {
            "scores": {str(seed): [vars(score) for score in scores] for seed, scores in self.scores.items()},
            "weights": {
                str(seed): {str(step): weights for step, weights in by_step.items()}
                for seed, by_step in self.weights.items()
            },
        }


def _validation_scorer(
    config: TrainPolicyConfig, run: RunFolder, state_columns: list[str], device
) -> ValidationScorer:
    """pi_b and FQE read train and val only, each with the real outcome reward."""
    splits = {}
    for name in ("train", "val"):
        table = read_trajectories(run.require(run.split(name), "preprocess"), ["reward_terminal"])
        require_state_columns([table], state_columns, "the training table")
        splits[name] = logged_steps(table, "reward_terminal")
    physician = fit_run_physician(
        run, splits["train"], splits["val"], KNNBehaviourConfig(), device=str(device)
    )
    return ValidationScorer(
        config.select,
        splits["train"],
        splits["val"],
        physician.probabilities("val", splits["val"]),
        seed=config.seeds[0],
        device=str(device),
        fqe_config=config.fqe,
    )


def _outcome_columns(cls, algo_config: StrictConfig) -> list[str]:
    """The data's own reward, read besides the one trained on where the paper's episodic memory
    (d3qn-ec's memory_reward outcome) or an environment model's death head (mb-ppo) learns from it."""
    reads = getattr(algo_config, "memory_reward", None) == "outcome" or getattr(cls, "reads_outcome", False)
    return [OUTCOME_REWARD_COLUMN] if reads else []


def _validation(cls, config: TrainPolicyConfig, run: RunFolder, state_columns: list[str]) -> dict[str, Any]:
    """`validation=` the val split's transitions on the reward trained on, for a learner whose fit
    takes it (d3qn-a scores its autoencoder there, moe chooses its gate, mb-ppo scores its model);
    None where the run has no such table or the training table is --data's."""
    if "validation" not in inspect.signature(cls.fit).parameters:
        return {}
    table = run.table_with_column("val", reward_column(config.reward)) if config.data is None else None
    if table is None:
        return {"validation": None}
    val = read_trajectories(
        table, [reward_column(config.reward), *_outcome_columns(cls, _algo_config(cls, config))]
    )
    require_state_columns([val], state_columns, "the training table")
    return {"validation": transitions_from_table(val, config.reward)}


def _kept(scores: list[CheckpointScore]) -> CheckpointScore | None:
    return next((score for score in scores if score.kept), None)


def _fit_each_seed(
    cls, algo_config, config: TrainPolicyConfig, run: RunFolder, transitions, quiet, state_columns: list[str]
):
    # every seed's checkpoint is read (and refused) before the first fit
    checkpoints = [_checkpoint(algo_config, config, run, [seed], "cpu") for seed in config.seeds]
    policies = []
    for seed, (resume_from, save_checkpoint) in zip(config.seeds, checkpoints):
        title = f"{config.algo} seed {seed}" + _resumed_from(resume_from)
        with progress_bar(title, total=1, quiet=quiet) as progress:  # fit sets the total
            policies.append(
                _learner(cls, algo_config, [seed], "cpu", run, state_columns).fit(
                    transitions,
                    N_ACTIONS,
                    progress=progress,
                    on_checkpoint=save_checkpoint,
                    resume_from=resume_from,
                )
            )
    return policies


def _learner(cls, algo_config, seeds: list[int], device, run: RunFolder, state_columns: list[str]):
    """The learner of these seeds; one that clusters the states gets the run's cached k-means, so
    that a later train-policy on the same states (another reward, algorithm or sitting) reuses it;
    one that reads a feature by name gets the state's columns (mb-ppo's SOFA reward)."""
    parameters = inspect.signature(cls).parameters
    options: dict[str, Any] = {"clustering": cached_clustering(run)} if "clustering" in parameters else {}
    if "state_columns" in parameters:
        options["state_columns"] = state_columns
    return cls(algo_config, seeds=seeds, device=device, **options)


def _length(algo_config: StrictConfig) -> int | None:
    """The steps an algorithm's config trains for (fqi-rf: iterations); None where it has no length."""
    return next((getattr(algo_config, key) for key in LENGTH_FIELDS if hasattr(algo_config, key)), None)


def checkpoint_path(config: TrainPolicyConfig, run: RunFolder, seeds: list[int]) -> Path:
    """Where the training of these seeds (one stack, or one seed) keeps its checkpoint."""
    return run.policies / ".checkpoints" / f"{config.stem}-s{'-'.join(map(str, seeds))}.pt"


def _checkpoint(
    algo_config, config: TrainPolicyConfig, run: RunFolder, seeds: list[int], device
) -> tuple[dict[str, Any] | None, Callable[[dict[str, Any]], None]]:
    """The checkpoint of these seeds: the state to resume from (None: start afresh) and the function
    that saves a state there, atomically, with the settings a resume must share."""
    path = checkpoint_path(config, run, seeds)
    resume_from, save_checkpoint = checkpoint(path, _resumable(algo_config), config.resume, device)
    if resume_from is not None:
        asked = _length(algo_config)
        if asked is not None and resume_from["step"] >= asked:  # what its last step learned is not in it
            raise UserInputError(
                f"--resume: {path} is after step {resume_from['step']}; ask for more "
                f"--steps than {asked}, or rerun without --resume to start again"
            )
    return resume_from, save_checkpoint


def _resumed_from(resume_from: dict[str, Any] | None) -> str:
    """What a progress title adds for a resumed fit: the checkpoint's step (tabular-q's, taken after
    its k-means, has none)."""
    if resume_from is None:
        return ""
    step = resume_from.get("step")
    return (
        " (resumed from its checkpoint)" if step is None else f" (resumed from the checkpoint at step {step})"
    )


def _resumable(algo_config) -> dict[str, Any]:
    """The settings a checkpoint must share with the run that resumes it: all but the run's length
    (more steps or iterations may be asked) and compile (a speed choice; the numbers agree to rounding)."""
    return algo_config.model_dump(mode="json", exclude={*LENGTH_FIELDS, "compile"})


def _write_policy(
    policy,
    config: TrainPolicyConfig,
    folder: Path,
    state_columns: list[str],
    data_path: Path | None,
    trained_on: dict[str, str] | None,
    scores: list[CheckpointScore] | None = None,
    checkpoint: bool = False,
) -> Path:
    """The policy's folder; a checkpoint's gets the weights and training.json only."""
    name = policy_name(config.stem, policy.seed)
    policy.save(folder, trained_on=trained_on)
    description = {
        "algo": config.algo,
        "reward": config.reward,
        "reward_column": reward_column(config.reward),
        "seed": policy.seed,
        "state_columns": state_columns,
        "data": str(data_path) if data_path is not None else None,
    }
    if scores:
        description["selected_by"] = config.select
        description["selected_step"] = next(score.step for score in scores if score.kept)
    if getattr(policy, "validation_", None):  # what the fit measured on val (d3qn-a, moe, mb-ppo)
        description["validation"] = policy.validation_[policy.seed]
    write_json(folder / "training.json", description)
    if not checkpoint:
        curve = pd.DataFrame(policy.curve_)
        write_table(folder / "curve.csv", curve)
        save_figure(folder / "curve.png", _curve_figure(curve, name))
        if scores:
            write_table(folder / "selection.csv", pd.DataFrame([vars(score) for score in scores]))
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
