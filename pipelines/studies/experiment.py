"""`experiment`: the paper's experiments as one resumable grid, run on a local process pool or Ray.

A TOML file (pipelines/configs/paper.toml, paper_small.toml) names the stages' settings and a list
of blocks, one per table or figure of the paper; each block is a small product of algorithms,
rewards, noise levels n, (eta1, eta2) pairs and episodic-return definitions. A **cell** is one
(reward setting, algorithm, reward, seed) and one row of the results; a **group** is the cells of
one (reward setting, algorithm, reward): `train-policy` of all its seeds at once (one stacked model
for a gradient learner), then one `evaluate` of all its policies with WDR and the simulator's
ground truth, a report row per seed, with the stages' own functions. The other learners (fqi-rf,
tabular-q) have no stacked model: each of their seeds is a group of its own, so the pool runs them
side by side. Cells that several blocks share (Figure 3's d3qn-ec/preference is Table 1's n = 0) run once,
and so do cells whose settings give the same reward (`GridPlan.twins`: on the terminal +-15 the
thresholds of Table 7 change no label): the later setting's cells copy the first's results, named
in their `same_as`.

The run folder (`--run DIR`):

    DIR/data/ ...                       preprocess, once per grid
    DIR/policies/, DIR/eval/            the cells on a logged reward (terminal, hand): no reward model
    DIR/settings/<setting>/             one run folder per reward setting (episodic, n, eta1, eta2):
                                        data/ links to DIR/data, its own reward/ and data/relabelled/
                                        (fit-reward of the methods its cells need, relabel: once), and
                                        the policies/ and eval/ of its cells
    DIR/experiment/grid.json            the grid's config
    DIR/experiment/stages/*.json        each shared stage's key: done when it matches
    DIR/experiment/cells/<cell id>.json each cell's result (or error) with its key
    DIR/experiment/trained/<cell id>.json each cell's trained policy: its training key and the
                                        sha256 of its folder's files
    DIR/experiment/training/[<setting>/]<algo>-<reward>-s<seeds>.json a group's training under way:
                                        its cells' training keys, written before it starts
    .../eval/<algo>-<reward>-s<seeds>/ a group's report, in its run folder (seeds joined: s0-1-2)
    DIR/experiment/results.parquet      one row per cell; curves.parquet: checkpoints along training;
                                        cohort.json: the test split's logged actions and dose bins
                                        and its return -> mortality curve (Figure 6)
                                        (with grid.json, all `experiment report` reads)

A cell id is `<setting>/<algo>-<reward>-s<seed>` (`<algo>-<reward>-s<seed>` on a logged reward).
A cell whose stored key matches (a hash of every setting it depends on, upstream stages included)
is skipped, so an interrupted grid resumes and a group trains and evaluates only its seeds still
missing; a failed cell is stored with its error and run again next time; the others go on. A group
whose policies were all trained (their training keys match and their folders are the files then
written) but whose evaluation was cut off is evaluated again without training again: an FQIRF seed
trains for an hour. A group cut off in its training resumes from its last checkpoint (train-policy's
--resume) where the record of its training under way holds the same training keys; otherwise the
checkpoint is removed and the group trains afresh.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import pyarrow.parquet
import pydantic
import torch

from pipelines.run.artifacts import RunFolder, file_sha256, write_json, write_parquet
from pipelines.run.behaviour_cache import fit_run_physician
from pipelines.run.progress import progress_bar
from pipelines.stages.config import (
    AlgoName,
    EvaluateConfig,
    FitRewardConfig,
    PreprocessConfig,
    RelabelConfig,
    RewardName,
    TrainPolicyConfig,
)
from pipelines.stages.evaluate import EVALUATE_PHASES, dose_ranges, paper_protocol, run_evaluate
from pipelines.stages.fit_reward import run_fit_reward
from pipelines.stages.preprocess import run_preprocess
from pipelines.stages.presets import PresetName
from pipelines.stages.relabel import run_relabel
from pipelines.stages.train_policy import checkpoint_path, policy_name, run_train_policy
from pipelines.studies.executors import LocalExecutor, RayExecutor
from pipelines.studies.resumable import resolved_algo_settings, settings_key, stored_if_current
from sepsis_rl.cohort.simulator import rollout
from sepsis_rl.config import StrictConfig
from sepsis_rl.data.episodic import episodic_column, training_return
from sepsis_rl.data.schema import STAY_COLUMN, reward_column
from sepsis_rl.data.table import read_trajectories
from sepsis_rl.data.views import logged_steps
from sepsis_rl.errors import UserInputError
from sepsis_rl.evaluation.plots import action_counts
from sepsis_rl.features.transform import CohortTransform
from sepsis_rl.policy.registry import ALGORITHMS, load_policy
from sepsis_rl.policy.trainer import GradientLearner
from sepsis_rl.reward.labels import preference_labels

LOGGED_REWARDS = ("terminal", "hand")  # in the data from preprocess: no reward model, no setting
# the fitted model behind each learned reward column (ircr and uniform need only R_ep, but relabel
# needs one fitted model: they get the cheaper RRD)
REWARD_MODEL = {
    "preference": "preference",
    "preference-norm": "preference",
    "rrd-biased": "rrd-biased",
    "rrd-unbiased": "rrd-unbiased",
    "ircr": None,
    "uniform": None,
}
FALLBACK_MODEL = "rrd-unbiased"
SHARED_DATA = ("train.parquet", "val.parquet", "test.parquet", "transform.json", "report.json")


class RewardSetting(StrictConfig):
    """What a reward model is fitted on: R_ep's definition, its training noise and the label thresholds."""

    episodic: Literal["terminal", "hand-sum"] = "terminal"
    noise: float = pydantic.Field(0.0, ge=0)
    eta1: float = 0.3
    eta2: float = 0.7

    @property
    def id(self) -> str:
        return f"{self.episodic}-n{self.noise:g}-eta{self.eta1:g}-{self.eta2:g}"


class Block(StrictConfig):
    """One table or figure of the paper: every algorithm x reward x n x (eta1, eta2) x episodic x seed."""

    name: str = pydantic.Field(description="the table or figure it feeds (figure3, table1, table6, table7)")
    algos: list[AlgoName] = pydantic.Field(min_length=1, description="the learners")
    rewards: list[RewardName] = pydantic.Field(min_length=1, description="the reward columns learned from")
    noise: list[float] = pydantic.Field([0.0], min_length=1, description="n of the training R_ep's noise")
    etas: list[tuple[float, float]] = pydantic.Field(
        [(0.3, 0.7)], min_length=1, description="(eta1, eta2) label thresholds of the preference model"
    )
    episodic: list[Literal["terminal", "hand-sum"]] = pydantic.Field(
        ["terminal"], min_length=1, description="R_ep: the terminal reward or the clipped sum of reward_hand"
    )
    curves: list[str] = pydantic.Field(
        [], description="<algo>-<reward> whose checkpoints are evaluated along training (Figure 7)"
    )


class ExperimentConfig(StrictConfig):
    preset: PresetName = pydantic.Field(
        "product",
        description="every stage's named defaults (pipelines/stages/presets.py): product or paper; "
        "a value the file gives wins",
    )
    preprocess: PreprocessConfig = pydantic.Field(
        PreprocessConfig(), description="the simulated cohort (input must stay empty: ground truth)"
    )
    fit_reward: FitRewardConfig = pydantic.Field(
        FitRewardConfig(),
        description="every reward model's training; method, noise, eta and episodic come from the grid",
    )
    steps: int = pydantic.Field(
        70_000,
        gt=0,
        description="gradient steps of every gradient learner (Table 5) whose algo_configs entry sets no steps of its own",
    )
    algo_configs: dict[str, dict[str, Any]] = pydantic.Field(
        {}, description="each algorithm's own settings, by --algo name (e.g. fqi-rf's n_trees)"
    )
    seeds: list[pydantic.NonNegativeInt] = pydantic.Field([0], min_length=1, description="one cell per seed")
    evaluate: EvaluateConfig = pydantic.Field(
        EvaluateConfig(ground_truth=True),
        description="each group's evaluation (policies, name and pool_seeds are the group's)",
    )
    curve_patients: int = pydantic.Field(500, gt=0, description="new patients per checkpoint (Figure 7)")
    device: str = pydantic.Field("cpu", description="every stage's device: auto, cpu, cuda or cuda:N")
    cpus_per_cell: float = pydantic.Field(1.0, gt=0, description="CPUs a Ray task (one group) asks for")
    gpus_per_cell: float = pydantic.Field(0.0, ge=0, description="GPUs a Ray task (one group) asks for")
    blocks: list[Block] = pydantic.Field(min_length=1, description="the tables and figures")

    @pydantic.model_validator(mode="before")
    @classmethod
    def _preset_of_every_stage(cls, values: Any) -> Any:
        """The grid's preset is that of its fit-reward and evaluate tables (unless a table names
        its own); train-policy's comes with each group's config (`GridPlan.train_config`)."""
        if not isinstance(values, dict) or "preset" not in values:
            return values
        values = dict(values)
        for section in ("fit_reward", "evaluate"):
            table = values.get(section, cls.model_fields[section].default.model_dump(exclude_unset=True))
            if isinstance(table, dict):
                values[section] = {"preset": values["preset"], **table}
        return values

    @pydantic.field_validator("algo_configs")
    @classmethod
    def _known_algos(cls, value: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        unknown = sorted(set(value) - set(ALGORITHMS))
        if unknown:
            raise ValueError(
                f"unknown algorithm(s) {', '.join(unknown)}; choose from {', '.join(ALGORITHMS)}"
            )
        return value

    @pydantic.model_validator(mode="after")
    def _simulated(self) -> ExperimentConfig:
        if self.preprocess.input is not None and self.evaluate.ground_truth:
            raise ValueError(
                "preprocess.input: the grid's ground truth needs the simulated cohort (leave it out)"
            )
        return self


class Cell(StrictConfig):
    setting: RewardSetting | None  # None: a logged reward, trained in DIR itself
    algo: str
    reward: str
    seed: int
    curve: bool = False
    blocks: list[str] = []

    @property
    def stem(self) -> str:
        return f"{self.algo}-{self.reward}"

    @property
    def name(self) -> str:
        return policy_name(self.stem, self.seed)

    @property
    def id(self) -> str:
        return self.name if self.setting is None else f"{self.setting.id}/{self.name}"

    @property
    def group_id(self) -> str:
        """The id of its (reward setting, algorithm, reward): the cell's id less its seed."""
        return self.stem if self.setting is None else f"{self.setting.id}/{self.stem}"


def grid_cells(config: ExperimentConfig) -> list[Cell]:
    """Every block's cells, each once (in the order first met), with the blocks it belongs to."""
    cells: dict[str, Cell] = {}
    for block in config.blocks:
        for algo in block.algos:
            for reward in block.rewards:
                settings = (
                    [None]
                    if reward in LOGGED_REWARDS
                    else [
                        RewardSetting(episodic=episodic, noise=noise, eta1=eta1, eta2=eta2)
                        for episodic in block.episodic
                        for noise in block.noise
                        for eta1, eta2 in block.etas
                    ]
                )
                for setting in settings:
                    for seed in config.seeds:
                        cell = Cell(
                            setting=setting,
                            algo=algo,
                            reward=reward,
                            seed=seed,
                            curve=f"{algo}-{reward}" in block.curves,
                        )
                        known = cells.setdefault(cell.id, cell)
                        known.curve = known.curve or cell.curve
                        if block.name not in known.blocks:
                            known.blocks = [*known.blocks, block.name]
    return list(cells.values())


# ---- the jobs (module level, so that pool and Ray workers can import them) -----------------------
class SettingJob(StrictConfig):
    root: Path
    setting: RewardSetting
    methods: list[str]
    fit_reward: FitRewardConfig
    device: str
    key: str


class GroupJob(StrictConfig):
    """The cells of one group still to run: trained in one `train-policy` (its seeds are
    `train.seeds`) and evaluated in one report."""

    root: Path  # the grid's run folder
    cells: list[Cell]
    keys: list[str]  # each cell's
    train_keys: list[str]  # each cell's training: what its policy folder depends on
    train: TrainPolicyConfig
    evaluate: EvaluateConfig
    curve_patients: int
    threads: int

    @property
    def setting(self) -> RewardSetting | None:
        return self.cells[0].setting

    @property
    def report_name(self) -> str:
        return f"{self.cells[0].stem}-s" + "-".join(str(cell.seed) for cell in self.cells)


def setting_folder(root: Path, setting: RewardSetting | None) -> RunFolder:
    return RunFolder(root if setting is None else root / "settings" / setting.id)


def fit_setting(job: SettingJob) -> dict[str, Any]:
    """fit-reward of each method on this setting's R_ep, then relabel, in the setting's run folder."""
    torch.set_num_threads(1)
    started = time.perf_counter()
    root, run = RunFolder(job.root), setting_folder(job.root, job.setting)
    _link_shared_data(root, run)
    for method in job.methods:
        fit = {
            **job.fit_reward.model_dump(),
            "method": method,
            "device": job.device,
            **job.setting.model_dump(),
        }
        run_fit_reward(FitRewardConfig.model_validate(fit), run, quiet=True)
    run_relabel(RelabelConfig(device=job.device), run, quiet=True)
    seconds = time.perf_counter() - started
    write_json(_stage_path(job.root, job.setting.id), {"key": job.key, "wall_seconds": seconds})
    return {"setting": job.setting.id, "methods": job.methods}


def _link_shared_data(root: RunFolder, run: RunFolder) -> None:
    """The setting reads the grid's preprocessed tables through links (one copy on disk), shares its
    KNN physician cache, and starts its manifest from the grid's preprocess entry (where the data
    came from: evaluate's ground truth checks it)."""
    run.data.mkdir(parents=True, exist_ok=True)
    for name in SHARED_DATA:
        link = run.data / name
        if not link.is_symlink():
            link.unlink(missing_ok=True)
            link.symlink_to(Path("../../..") / "data" / name)
    (root.eval / ".cache").mkdir(parents=True, exist_ok=True)
    cache = run.eval / ".cache"
    if not cache.is_symlink():
        run.eval.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(cache, ignore_errors=True)
        cache.symlink_to(Path("../../..") / "eval" / ".cache")
    stages = json.loads(root.manifest.read_text())["stages"]
    write_json(run.manifest, {"stages": [entry for entry in stages if entry["stage"] == "preprocess"][-1:]})


def run_group(job: GroupJob) -> dict[str, Any]:
    """Train the group's seeds (one stacked model for a gradient learner), evaluate all their
    policies in one report with a row per seed, and store each seed's result."""
    torch.set_num_threads(job.threads)
    started = time.perf_counter()
    run = setting_folder(job.root, job.setting)
    folders = {cell.name: run.policies / cell.name for cell in job.cells}
    if not all(
        _trained(job.root, cell, key, folders[cell.name]) for cell, key in zip(job.cells, job.train_keys)
    ):
        run_train_policy(_resumable_training(job, run), run, quiet=True)
        for cell, key in zip(job.cells, job.train_keys):
            write_json(
                _trained_path(job.root, cell), {"key": key, "files": _folder_digest(folders[cell.name])}
            )
    torch.set_num_threads(job.threads)  # train-policy keeps one thread (train_policy.py)
    trained = time.perf_counter()
    evaluate = job.evaluate.model_copy(
        update={"policies": [str(folder) for folder in folders.values()], "name": job.report_name}
    )
    run_evaluate(evaluate, run, quiet=True)
    evaluated = time.perf_counter()
    # the group's stages, each seed's cell stores them (benchmarks/experiment.py reads them)
    out = run.eval / job.report_name
    report = json.loads((out / "report.json").read_text())
    evaluate_timing = json.loads((out / "timing.json").read_text())
    timing = {
        "group_seeds": len(job.cells),
        "threads": job.threads,
        "train_seconds": trained - started,
        "evaluate_seconds": evaluated - trained,
        "evaluate_phases": evaluate_timing["seconds"],  # where evaluate's time went
        # an evaluate that read FQE fits from the cache took less than a fresh one
        "fqe_fits_cached": evaluate_timing["fqe_fits"]["cached"],
    }
    physician, *rows = report["rows"]
    row_of = {Path(row["folders"][0]).name: row for row in rows}
    steps = pd.read_parquet(out / "steps.parquet", columns=["policy", "greedy_action"])
    share = (time.perf_counter() - started) / len(job.cells)  # each seed's part of the group's time
    for cell, key in zip(job.cells, job.keys):
        curve_started = time.perf_counter()
        greedy = steps.loc[steps["policy"] == cell.name, "greedy_action"].to_numpy()
        result = {
            **_seed_result(report["estimator"], physician, row_of[cell.name], report.get("physician_model")),
            "greedy_action_counts": action_counts(greedy).tolist(),
            "curve": _training_curve(job, run, folders[cell.name]) if cell.curve else [],
        }
        result["wall_seconds"] = share + time.perf_counter() - curve_started
        timing["curve_seconds"] = time.perf_counter() - curve_started
        write_json(
            _cell_path(job.root, cell), {"key": key, "status": "ok", "result": result, "timing": timing}
        )
    return {"group": job.cells[0].group_id, "seeds": job.train.seeds}


def _seed_result(
    estimator: str, physician: dict[str, Any], row: dict[str, Any], physician_model: dict[str, Any] | None
) -> dict[str, Any]:
    """One seed's numbers from its row of the group's report (and the physician's row, and the KNN
    physician model's truth). `true_mortality` is of the evaluated form (the grid's
    evaluate.policy_form), `greedy_true_mortality` of the greedy policy that would be deployed."""
    wdr = row["estimators"]["wdr"]  # whichever estimator the report leads with
    truth = row.get("true_mortality_ci", [None, None])
    greedy = row.get("greedy_true_mortality_ci", [None, None])
    physician_truth = physician.get("true_mortality_ci", [None, None])
    model = physician_model or {}
    model_truth = model.get("true_mortality_ci", [None, None])
    return {
        "wdr": wdr["value"],
        "wdr_low": wdr["interval"][0],
        "wdr_high": wdr["interval"][1],
        "ess": wdr["ess"],
        "estimator": estimator,
        "estimated_mortality": row["estimated_mortality"],
        "true_mortality": row.get("true_mortality"),
        "true_mortality_low": truth[0],
        "true_mortality_high": truth[1],
        "paper_wdr": row.get("paper_wdr"),
        "physician_wdr": physician["value"],
        "physician_estimated_mortality": physician["estimated_mortality"],
        "physician_true_mortality": physician.get("true_mortality"),
        "greedy_true_mortality": row.get("greedy_true_mortality"),
        "greedy_true_mortality_low": greedy[0],
        "greedy_true_mortality_high": greedy[1],
        "physician_true_mortality_low": physician_truth[0],
        "physician_true_mortality_high": physician_truth[1],
        "physician_model_true_mortality": model.get("true_mortality"),
        "physician_model_true_mortality_low": model_truth[0],
        "physician_model_true_mortality_high": model_truth[1],
    }


def _training_curve(job: GroupJob, run: RunFolder, folder: Path) -> list[dict[str, Any]]:
    """Figure 7: each checkpoint's WDR as the paper computed it (its own Q, the learned reward) and
    its true mortality (greedy, on `curve_patients` new patients)."""
    transform = CohortTransform.from_dict(json.loads(run.transform.read_text()))
    tables = {
        split: read_trajectories(run.split(split), ["reward_terminal"]) for split in ("train", "val", "test")
    }
    state_columns = tables["train"].state_columns
    steps = {split: logged_steps(table, "reward_terminal") for split, table in tables.items()}
    physician = fit_run_physician(run, steps["train"], steps["val"], job.evaluate.behaviour)
    checkpoints = sorted((folder / "checkpoints").glob("step-*"), key=lambda path: int(path.name[5:]))
    policies = {checkpoint: load_policy(checkpoint) for checkpoint in checkpoints}
    wdr = paper_protocol(run, policies, physician, steps["train"], steps["test"], state_columns, "cpu")
    return [
        {
            "step": int(checkpoint.name[5:]),
            "paper_wdr": wdr.get(checkpoint),
            "true_mortality": rollout(policy, job.curve_patients, job.evaluate.seed, transform).mortality,
        }
        for checkpoint, policy in policies.items()
    ]


# ---- the grid --------------------------------------------------------------------------------------
def _stage_path(root: Path, name: str) -> Path:
    return root / "experiment" / "stages" / f"{name}.json"


def _cell_path(root: Path, cell: Cell) -> Path:
    return root / "experiment" / "cells" / f"{cell.id}.json"


def _trained_path(root: Path, cell: Cell) -> Path:
    return root / "experiment" / "trained" / f"{cell.id}.json"


def _training_record(job: GroupJob) -> tuple[Path, str]:
    """The record of the group's training under way and its key: the group's training keys, which
    hold the data and reward that the checkpoint's own settings do not."""
    folder = job.root / "experiment" / "training"
    record = (folder if job.setting is None else folder / job.setting.id) / f"{job.report_name}.json"
    return record, settings_key({"train_keys": job.train_keys})


def _resumable_training(job: GroupJob, run: RunFolder) -> TrainPolicyConfig:
    """The group's train-policy, resumed from its checkpoint where an earlier sitting of this very
    training wrote it: its record is written before it starts, the stale checkpoint removed first,
    so that no sitting resumes another training's state."""
    record, key = _training_record(job)
    resume = stored_if_current(record, key) is not None
    if not resume:
        checkpoint_path(job.train, run, job.train.seeds).unlink(missing_ok=True)
        write_json(record, {"key": key})
    return job.train.model_copy(update={"resume": resume})


def _resumed_step(job: GroupJob) -> str | None:
    """What `--dry-run` says of a group whose training resumes: the step of its checkpoint."""
    record, key = _training_record(job)
    path = checkpoint_path(job.train, setting_folder(job.root, job.setting), job.train.seeds)
    if stored_if_current(record, key) is None or not path.is_file():
        return None
    step = torch.load(path, map_location="cpu", weights_only=True).get("step")
    return "its checkpoint" if step is None else f"its checkpoint at step {step}"


def _folder_digest(folder: Path) -> dict[str, str]:
    """sha256 of each file in a policy folder (its checkpoints too), by path inside it."""
    return {
        path.relative_to(folder).as_posix(): file_sha256(path)
        for path in sorted(folder.rglob("*"))
        if path.is_file()
    }


def _trained(root: Path, cell: Cell, key: str, folder: Path) -> bool:
    """Whether the cell's policy folder is the one its grid trained with this training key: not
    replaced since (by another grid or a train-policy by hand)."""
    stored = stored_if_current(_trained_path(root, cell), key)
    return stored is not None and folder.is_dir() and stored["files"] == _folder_digest(folder)


class GridPlan:
    """The keys of the grid's stages and cells, and the jobs they make."""

    def __init__(self, config: ExperimentConfig, root: Path, threads: int) -> None:
        self.config, self.root, self.threads = config, root, threads
        self.cells = grid_cells(config)
        self.preprocess = config.preprocess
        self.preprocess_key = settings_key({"preprocess": self.preprocess.model_dump(mode="json")})
        self.physician_key = settings_key(
            {"data": self.preprocess_key, "behaviour": config.evaluate.behaviour.model_dump(mode="json")}
        )
        models: dict[str, tuple[RewardSetting, set[str]]] = {}
        for cell in self.cells:
            if cell.setting is not None:
                models.setdefault(cell.setting.id, (cell.setting, set()))[1].add(REWARD_MODEL[cell.reward])
        self.settings = {
            setting_id: self._setting_job(setting, sorted(needed - {None}) or [FALLBACK_MODEL])
            for setting_id, (setting, needed) in models.items()
        }

    def _setting_job(self, setting: RewardSetting, methods: list[str]) -> SettingJob:
        fit = self.config.fit_reward.model_dump(
            mode="json", exclude={"method", "device", *RewardSetting.model_fields}
        )
        key = settings_key(
            {"data": self.preprocess_key, "setting": setting.model_dump(), "methods": methods, "fit": fit}
        )
        return SettingJob(
            root=self.root,
            setting=setting,
            methods=methods,
            fit_reward=self.config.fit_reward,
            device=self.config.device,
            key=key,
        )

    @property
    def evaluate(self) -> EvaluateConfig:
        """Every group's evaluation: one report row per seed."""
        return self.config.evaluate.model_copy(update={"device": self.config.device, "pool_seeds": False})

    def train_config(self, cells: list[Cell]) -> TrainPolicyConfig:
        """`train-policy` of these cells of one group, their seeds together."""
        config, cell = self.config, cells[0]
        gradient = issubclass(ALGORITHMS[cell.algo], GradientLearner)
        algo_config = config.algo_configs.get(cell.algo, {})
        # an algorithm's own length wins: mb-ppo's steps are PPO updates, not a Q-network's steps
        steps = algo_config.get("steps", config.steps) if gradient else None
        return TrainPolicyConfig(
            algo=cell.algo,
            reward=cell.reward,
            seeds=[cell.seed for cell in cells],
            steps=steps,
            device=config.device,
            algo_config=algo_config,
            keep_checkpoints=gradient and cell.curve,
            preset=config.preset,
        )

    def cell_key(self, cell: Cell) -> str:
        """The hash of what the cell's result depends on. Not the seeds trained beside it: each seed of
        a stack is a network of its own, the same as trained alone up to float rounding."""
        return settings_key(
            {
                **self._training_inputs(cell),
                # nor how the report groups its rows: a seed's row has the numbers it has alone
                "evaluate": self.evaluate.model_dump(mode="json", exclude={"policies", "name", "pool_seeds"}),
                "curve_patients": self.config.curve_patients if cell.curve else None,
            }
        )

    def train_key(self, cell: Cell) -> str:
        """The hash of what the cell's policy folder depends on: its cell key less the evaluation."""
        return settings_key(self._training_inputs(cell))

    def _training_inputs(self, cell: Cell) -> dict[str, Any]:
        upstream = self.settings[cell.setting.id].key if cell.setting else self.preprocess_key
        return {
            "upstream": upstream,
            "train": self.train_config([cell]).model_dump(mode="json"),
            "algo_settings": resolved_algo_settings(cell.algo, self.config.algo_configs.get(cell.algo, {})),
        }

    def group_jobs(self, cells: list[Cell]) -> list[GroupJob]:
        """The cells by group, in the order first met: one job per group of a gradient learner (its
        seeds in one stacked model), one per seed of the others (the pool runs them side by side)."""
        groups: dict[str, list[Cell]] = {}
        for cell in cells:
            stacked = issubclass(ALGORITHMS[cell.algo], GradientLearner)
            groups.setdefault(cell.group_id if stacked else cell.id, []).append(cell)
        return [
            GroupJob(
                root=self.root,
                cells=members,
                keys=[self.cell_key(cell) for cell in members],
                train_keys=[self.train_key(cell) for cell in members],
                train=self.train_config(members),
                evaluate=self.evaluate,
                curve_patients=self.config.curve_patients,
                threads=self.threads,
            )
            for members in groups.values()
        ]

    def reward_digest(self, root: Path, setting: RewardSetting, reward: str) -> str | None:
        """sha256 of the learned reward column a cell of this setting learns from, over the train,
        val and test splits (all train-policy and evaluate read of the setting); None while the
        setting is not fitted with its current key."""
        if stored_if_current(_stage_path(root, setting.id), self.settings[setting.id].key) is None:
            return None
        run, column, digest = setting_folder(root, setting), reward_column(reward), hashlib.sha256()
        for split in ("train", "val", "test"):
            table = run.table_with_column(split, column)
            if table is None:
                return None
            values = pyarrow.parquet.read_table(table, columns=[column]).column(0).to_numpy()
            digest.update(np.ascontiguousarray(values, dtype=np.float64).tobytes())
        return digest.hexdigest()

    def twins(self, root: Path) -> dict[str, Cell]:
        """Each cell whose reward column is, value for value, that of a cell of an earlier fitted
        setting (the grid's order) with the same algorithm, reward and seed: that cell. Their
        inputs are the same (the data, the reward, the seed, every config), and a run is
        deterministic, so the grid copies the twin's result rather than train the same policy again
        (on the terminal +-15 every (eta1, eta2) of Table 7 gives every stay the label of (0.3, 0.7):
        the same reward model, the same reward)."""
        first: dict[tuple[str, str], str] = {}  # (reward, digest) -> the first setting with it
        twin_setting: dict[tuple[str, str], str] = {}  # (setting id, reward) -> that setting
        learned = sorted({(cell.setting.id, cell.reward) for cell in self.cells if cell.setting})
        order = {setting_id: index for index, setting_id in enumerate(self.settings)}
        for setting_id, reward in sorted(learned, key=lambda pair: (order[pair[0]], pair[1])):
            digest = self.reward_digest(root, self.settings[setting_id].setting, reward)
            if digest is not None:
                canonical = first.setdefault((reward, digest), setting_id)
                if canonical != setting_id:
                    twin_setting[(setting_id, reward)] = canonical
        by_id = {cell.id: cell for cell in self.cells}
        twins = {}
        for cell in self.cells:
            if cell.setting is not None and (cell.setting.id, cell.reward) in twin_setting:
                twin = by_id.get(f"{twin_setting[(cell.setting.id, cell.reward)]}/{cell.name}")
                if twin is not None and (twin.curve or not cell.curve):
                    twins[cell.id] = twin
        return twins


def run_experiment(
    config: ExperimentConfig,
    run: RunFolder,
    executor: LocalExecutor | RayExecutor,
    only: str | None = None,
    dry_run: bool = False,
    quiet: bool = False,
) -> dict[str, Any]:
    """Run every cell of the grid (those matching `only`, comma-separated globs) not done yet, a group
    of seeds at a time, after the shared stages they need; write the results table. With `dry_run`,
    only say what is done and what would run, group by group."""
    # a group's torch threads: its Ray task's CPUs, or the pool's share of the cores (its FQE fits
    # and rollouts use them; training keeps one, train_policy.py)
    threads = int(executor.cpus) if isinstance(executor, RayExecutor) else executor.threads_per_job
    plan = GridPlan(config, run.root, max(1, threads))
    globs = only.split(",") if only is not None else ["*"]
    cells = [cell for cell in plan.cells if any(fnmatch.fnmatch(cell.id, glob) for glob in globs)]
    if not cells:
        raise UserInputError(f"--only {only}: matches none of the grid's {len(plan.cells)} cells")
    done = {cell.id for cell in cells if _finished(run.root, cell, plan.cell_key(cell))}
    jobs = plan.group_jobs([cell for cell in cells if cell.id not in done])
    todo = sum(len(job.cells) for job in jobs)
    settings = {job.setting.id: plan.settings[job.setting.id] for job in jobs if job.setting}
    stale_settings = [
        job
        for job in settings.values()
        if stored_if_current(_stage_path(run.root, job.setting.id), job.key) is None
    ]
    preprocess_done = stored_if_current(_stage_path(run.root, "preprocess"), plan.preprocess_key) is not None
    if dry_run:
        twins = plan.twins(run.root)  # among the settings fitted so far
        to_copy = [cell for job in jobs for cell in job.cells if cell.id in twins]
        groups: dict[str, list[Cell]] = {}
        for cell in cells:
            groups.setdefault(cell.group_id, []).append(cell)
        return {
            "preprocess": "done" if preprocess_done else "to run",
            **{
                f"reward setting {job.setting.id}": "to run (" + ", ".join(job.methods) + ")"
                for job in stale_settings
            },
            **{group_id: _group_state(members, done, twins) for group_id, members in groups.items()},
            **{
                f"training of {job.cells[0].group_id}-s{'-'.join(map(str, job.train.seeds))}": (
                    f"resumes from {step}"
                )
                for job in jobs
                if (step := _resumed_step(job)) is not None
            },
            "cells": f"{len(cells)} ({len(done)} done, {todo - len(to_copy)} to run"
            + (f", {len(to_copy)} to copy from a twin)" if to_copy else ")"),
        }
    write_json(run.root / "experiment" / "grid.json", config.model_dump(mode="json"))
    if jobs and not preprocess_done:
        started = time.perf_counter()
        run_preprocess(plan.preprocess, run, quiet)
        seconds = time.perf_counter() - started
        write_json(_stage_path(run.root, "preprocess"), {"key": plan.preprocess_key, "wall_seconds": seconds})
    if jobs and stored_if_current(_stage_path(run.root, "physician"), plan.physician_key) is None:
        started = time.perf_counter()
        _cache_physician(config.evaluate, run, quiet)
        seconds = time.perf_counter() - started
        write_json(_stage_path(run.root, "physician"), {"key": plan.physician_key, "wall_seconds": seconds})
    failed: dict[str, str] = {}
    if stale_settings:
        with progress_bar("reward settings", total=len(stale_settings), quiet=quiet) as progress:
            for index, (job, outcome) in enumerate(executor.map(fit_setting, stale_settings)):
                if outcome.error is not None:
                    failed[job.setting.id] = outcome.error
                progress(index + 1, failed=len(failed))
    blocked = [job for job in jobs if job.setting is not None and job.setting.id in failed]
    for job in blocked:
        _store_failure(job, f"reward setting {job.setting.id} failed: {failed[job.setting.id]}")
    # a cell whose reward equals an earlier setting's is that setting's cell: run the twin (if it is
    # not done) and copy its result
    twins = plan.twins(run.root)
    pending = [cell for job in jobs if job not in blocked for cell in job.cells]
    copies = [cell for cell in pending if cell.id in twins]
    to_run = {cell.id: cell for cell in pending if cell.id not in twins}
    for cell in copies:
        twin = twins[cell.id]
        if not _finished(run.root, twin, plan.cell_key(twin)):
            to_run.setdefault(twin.id, twin)
    runnable = plan.group_jobs(list(to_run.values()))
    group_failures = 0
    with progress_bar("experiment groups", total=len(runnable), quiet=quiet) as progress:
        for index, (job, outcome) in enumerate(executor.map(run_group, runnable)):
            if outcome.error is not None:
                _store_failure(job, outcome.error)
                group_failures += 1
            _write_tables(plan, run.root)  # after every group: an interrupted grid has its table too
            progress(index + 1, failed=group_failures)
    for cell in copies:
        _copy_twin(plan, run.root, cell, twins[cell.id])
    results = _write_tables(plan, run.root)
    errors = results[results["status"] == "failed"] if len(results) else results
    copied = f", {len(copies)} copied from a twin with the same reward" if copies else ""
    return {
        "cells": f"{len(cells)} ({len(done)} already finished and skipped, {sum(len(job.cells) for job in runnable)} run{copied})",
        "groups": f"{len(runnable)} run",
        "failed": len(errors),
        **{f"failed {row.cell}": row.error for row in errors.itertuples()},
        "results": str(run.root / "experiment" / "results.parquet"),
    }


def _group_state(cells: list[Cell], done: set[str], twins: dict[str, Cell]) -> str:
    """What `--dry-run` says of a group: which of its seeds are done and which are to run (or to be
    copied from their twins)."""
    finished = ", ".join(str(cell.seed) for cell in cells if cell.id in done)
    missing = ", ".join(str(cell.seed) for cell in cells if cell.id not in done)
    copied = [cell for cell in cells if cell.id not in done and cell.id in twins]
    if not missing:
        return f"done (seeds {finished})"
    if copied:
        twin = twins[copied[0].id].group_id
        return f"the same reward as {twin}: seeds {missing} to copy from it" + (
            f" (seeds {finished} done)" if finished else ""
        )
    if not finished:
        return f"to run (seeds {missing})"
    return f"seeds {finished} done, {missing} to run"


def _write_tables(plan: GridPlan, root: Path) -> pd.DataFrame:
    """DIR/experiment/results.parquet, curves.parquet and cohort.json from the stored cells and the
    data; the results."""
    results, curves = results_table(plan, root)
    write_parquet(root / "experiment" / "results.parquet", results)
    write_parquet(root / "experiment" / "curves.parquet", curves)
    run = RunFolder(root)
    if run.split("test").is_file():
        iv_ranges, vaso_ranges = dose_ranges(run)
        test = read_trajectories(run.split("test"))
        cohort = {
            "test_stays": int(test.frame[STAY_COLUMN].nunique()),
            "physician_action_counts": action_counts(test.actions()).tolist(),
            "iv_fluid_ranges": iv_ranges,
            "vasopressor_ranges": vaso_ranges,
        }
        curve = _mortality_curve(plan, root)
        if curve is not None:
            cohort["mortality_curve"] = curve
        write_json(root / "experiment" / "cohort.json", cohort)
    return results


def _mortality_curve(plan: GridPlan, root: Path) -> dict[str, Any] | None:
    """Figure 6's curve (the test stays' real mortality per return bin) as a group's report holds
    it: every cell's evaluate fits the same one (one test split, the grid's evaluation reward)."""
    for path in sorted(root.glob("eval/*/report.json")) + sorted(root.glob("settings/*/eval/*/report.json")):
        report = json.loads(path.read_text())
        if (
            report.get("eval_reward") == reward_column(plan.evaluate.eval_reward)
            and "mortality_curve" in report
        ):
            return report["mortality_curve"]
    return None


def _finished(root: Path, cell: Cell, key: str) -> bool:
    stored = stored_if_current(_cell_path(root, cell), key)
    return stored is not None and stored["status"] == "ok"


def _copy_twin(plan: GridPlan, root: Path, cell: Cell, twin: Cell) -> None:
    """Store the twin's result as the cell's (`same_as` names it; no time spent), or the cell failed
    where the twin has no result."""
    key = plan.cell_key(cell)
    stored = stored_if_current(_cell_path(root, twin), plan.cell_key(twin))
    if stored is None or stored["status"] != "ok":
        reason = (stored or {}).get("error", "not run")
        error = f"its twin {twin.id} (the same reward) has no result: {reason}"
        write_json(_cell_path(root, cell), {"key": key, "status": "failed", "error": error})
        return
    result = {
        **stored["result"],
        "wall_seconds": 0.0,
        "curve": stored["result"]["curve"] if cell.curve else [],
    }
    timing = {
        "threads": stored.get("timing", {}).get("threads"),
        "same_as": twin.group_id,
        "train_seconds": 0.0,
        "evaluate_seconds": 0.0,
        "evaluate_phases": dict.fromkeys(EVALUATE_PHASES, 0.0),
        "fqe_fits_cached": 0,
        "curve_seconds": 0.0,
    }
    write_json(
        _cell_path(root, cell),
        {"key": key, "status": "ok", "same_as": twin.id, "result": result, "timing": timing},
    )


def _store_failure(job: GroupJob, error: str) -> None:
    """Each of the group's cells that has no result yet is stored failed with the group's error (a
    seed whose result was stored before the group failed keeps it)."""
    for cell, key in zip(job.cells, job.keys):
        if not _finished(job.root, cell, key):
            write_json(_cell_path(job.root, cell), {"key": key, "status": "failed", "error": error})


def _cache_physician(evaluate: EvaluateConfig, run: RunFolder, quiet: bool) -> None:
    """The KNN physician's neighbour counts of every split a cell's evaluate reads, searched once
    here rather than by the first cells at the same time."""
    reward = reward_column(evaluate.eval_reward)
    steps = {
        split: logged_steps(read_trajectories(run.split(split), [reward]), reward)
        for split in ("train", "val", "test")
    }
    physician = fit_run_physician(run, steps["train"], steps["val"], evaluate.behaviour, quiet=quiet)
    physician.counts("test", steps["test"])
    if evaluate.form.needs_behaviour and evaluate.wdr and evaluate.q_model == "fqe":
        physician.counts("train", steps["train"])


RESULT_COLUMNS = (
    "wdr",
    "wdr_low",
    "wdr_high",
    "ess",
    "estimated_mortality",
    "true_mortality",
    "true_mortality_low",
    "true_mortality_high",
    "paper_wdr",
    "physician_wdr",
    "physician_estimated_mortality",
    "physician_true_mortality",
    "greedy_true_mortality",
    "greedy_true_mortality_low",
    "greedy_true_mortality_high",
    "physician_true_mortality_low",
    "physician_true_mortality_high",
    "physician_model_true_mortality",
    "physician_model_true_mortality_low",
    "physician_model_true_mortality_high",
    "wall_seconds",
)


SETTING_COLUMNS = (
    "labels_changed",
    "label_stays",
    "reward_val_log_loss",
    "reward_majority_log_loss",
    "setting_wall_seconds",
)


def setting_summaries(plan: GridPlan, root: Path) -> dict[str, dict[str, Any]]:
    """What each reward setting's rows carry of it: how many training stays' preference labels
    differ from those of the default setting on the same R_ep (n = 0, (0.3, 0.7)), of how many;
    the preference model's val log-loss beside the majority label's; the setting's fit time."""
    run = RunFolder(root)
    if not plan.settings or not run.split("train").is_file():
        return {}
    episodics = sorted({job.setting.episodic for job in plan.settings.values()})
    train = read_trajectories(run.split("train"), [episodic_column(episodic) for episodic in episodics]).frame
    seed = plan.config.fit_reward.seed

    def labels(setting: RewardSetting) -> np.ndarray:
        returns = training_return(train, setting.episodic, setting.noise, seed)
        return preference_labels(returns, setting.eta1, setting.eta2)

    defaults = {episodic: labels(RewardSetting(episodic=episodic)) for episodic in episodics}
    summaries = {}
    for setting_id, job in plan.settings.items():
        own = labels(job.setting)
        metrics_path = setting_folder(root, job.setting).reward / "preference" / "metrics.json"
        metrics = json.loads(metrics_path.read_text()) if metrics_path.is_file() else {}
        stage = stored_if_current(_stage_path(root, setting_id), job.key) or {}
        summaries[setting_id] = {
            "labels_changed": int((own != defaults[job.setting.episodic]).sum()),
            "label_stays": len(own),
            "reward_val_log_loss": metrics.get("val_log_loss"),
            "reward_majority_log_loss": metrics.get("majority_log_loss"),
            "setting_wall_seconds": stage.get("wall_seconds"),
        }
    return summaries


def results_table(plan: GridPlan, root: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """One row per cell of the grid with a stored result of its current key; the curves' rows."""
    rows, curves = [], []
    settings = setting_summaries(plan, root)
    for cell in plan.cells:
        stored = stored_if_current(_cell_path(root, cell), plan.cell_key(cell))
        if stored is None:
            continue
        setting = cell.setting or RewardSetting()
        described = {
            "cell": cell.id,
            "blocks": ",".join(cell.blocks),
            "setting": cell.setting.id if cell.setting else "logged",
            "episodic": setting.episodic if cell.setting else None,
            "noise": setting.noise if cell.setting else None,
            "eta1": setting.eta1 if cell.setting else None,
            "eta2": setting.eta2 if cell.setting else None,
            "algo": cell.algo,
            "reward": cell.reward,
            "seed": cell.seed,
            "steps": plan.train_config([cell]).steps,
            "policy_form": plan.evaluate.policy_form,
        }
        result = stored.get("result", {})
        rows.append(
            {
                **described,
                "preset": plan.config.preset,
                "status": stored["status"],
                "error": stored.get("error"),
                "same_as": stored.get("same_as"),
                **{column: result.get(column, np.nan) for column in RESULT_COLUMNS},
                # every true mortality of the row is of this many simulated patients, the same ones
                "ground_truth_patients": plan.evaluate.ground_truth_patients,
                **{column: settings.get(described["setting"], {}).get(column) for column in SETTING_COLUMNS},
                "greedy_action_counts": result.get("greedy_action_counts"),
            }
        )
        curves += [
            {
                "cell": cell.id,
                "algo": cell.algo,
                "reward": cell.reward,
                "seed": cell.seed,
                "preset": plan.config.preset,
                **point,
            }
            for point in result.get("curve", [])
        ]
    results = pd.DataFrame(rows)
    for column in (*RESULT_COLUMNS, *SETTING_COLUMNS):  # None (no ground truth, ...) -> NaN, one dtype
        if column in results:
            results[column] = pd.to_numeric(results[column], errors="coerce")
    return results, pd.DataFrame(
        curves, columns=["cell", "algo", "reward", "seed", "step", "paper_wdr", "true_mortality"]
    )


def grid_timing(config: ExperimentConfig, root: Path) -> pd.DataFrame:
    """Where a grid's time went, from what its stages and cells stored: one row per shared stage
    (preprocess, the KNN physician search, each reward setting's fits and relabel) and per group of
    seeds run together (its train-policy, its evaluate, its cells' training curves), with the
    blocks its cells feed. Rows of stages or groups not run (or stale) have `done` false and no
    seconds; a group run before its timings were stored has none either. `fqe_fits_cached` counts
    the FQE fits a group's evaluate read from the cache instead of fitting (its time is then not a
    fresh run's; none where unknown); `evaluate_<phase>_seconds` split the evaluate's time by the
    phases of its timing.json (EVALUATE_PHASES); `same_as` names the group whose results a copied
    group took (`GridPlan.twins`: it took no time)."""
    plan = GridPlan(config, root, 1)
    rows: list[dict[str, Any]] = []
    shared = [("stage", "preprocess", plan.preprocess_key), ("stage", "physician", plan.physician_key)]
    shared += [("setting", setting_id, job.key) for setting_id, job in plan.settings.items()]
    for kind, name, key in shared:
        stored = stored_if_current(_stage_path(root, name), key)
        rows.append(
            {
                "kind": kind,
                "name": name,
                "done": stored is not None,
                "wall_seconds": (stored or {}).get("wall_seconds"),
            }
        )
    for job in plan.group_jobs(plan.cells):
        stored = [stored_if_current(_cell_path(root, cell), key) for cell, key in zip(job.cells, job.keys)]
        finished = [payload for payload in stored if payload is not None and payload["status"] == "ok"]
        timings = [payload["timing"] for payload in finished if "timing" in payload]
        # a group resumed after an interruption ran in several sittings: each sitting's stages once
        sittings = {(timing["train_seconds"], timing["evaluate_seconds"]): timing for timing in timings}
        train = sum(seconds for seconds, _ in sittings) if timings else None
        evaluate = sum(seconds for _, seconds in sittings) if timings else None
        # None where a sitting ran before the count was stored
        cached = [timing.get("fqe_fits_cached") for timing in sittings.values()]
        phases = [timing.get("evaluate_phases") for timing in sittings.values()]
        phase_seconds = {
            f"evaluate_{phase}_seconds": sum(sitting[phase] for sitting in phases)
            if timings and None not in phases
            else None
            for phase in EVALUATE_PHASES
        }
        curves = sum(timing.get("curve_seconds", 0.0) for timing in timings) if timings else None
        twins = {timing["same_as"] for timing in timings if "same_as" in timing}
        rows.append(
            {
                "kind": "group",
                "name": job.cells[0].group_id if len(job.cells) > 1 else job.cells[0].id,
                "algo": job.cells[0].algo,
                "reward": job.cells[0].reward,
                "blocks": ",".join(sorted({block for cell in job.cells for block in cell.blocks})),
                "seeds": len(job.cells),
                "done": len(finished) == len(job.cells),
                "threads": timings[0]["threads"] if timings else None,
                "train_seconds": train,
                "evaluate_seconds": evaluate,
                "curve_seconds": curves,
                "wall_seconds": train + evaluate + curves if timings else None,
                "fqe_fits_cached": sum(cached) if timings and None not in cached else None,
                # copied from its twin's cells (the same reward): it took no time of its own
                "same_as": ", ".join(sorted(twins)) or None,
                **phase_seconds,
            }
        )
    return pd.DataFrame(rows)
