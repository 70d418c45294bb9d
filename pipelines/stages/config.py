"""Every stage's config model, the one definition of its options: the CLI builds each command's
flags, help and defaults from these fields, and `--config` TOML tables are checked against them.
Apart from the stages so that `sepsis-rl COMMAND --help` imports no torch, scikit-learn or
matplotlib: this module and what it imports stay light (a test checks it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import pydantic

from pipelines.stages.presets import ALGO_PRESETS, PresetConfig
from sepsis_rl.cohort.presets import COLUMNS_DESCRIPTION
from sepsis_rl.config import Discount, Seeds, StrictConfig, comma_list
from sepsis_rl.data.schema import REWARD_NAMES
from sepsis_rl.errors import UserInputError
from sepsis_rl.evaluation.config import (
    ESTIMATOR_NAMES,
    MODEL_ESTIMATORS,
    FQEConfig,
    KNNBehaviourConfig,
    Selector,
)
from sepsis_rl.evaluation.forms import PolicyForm
from sepsis_rl.features.rewards import HandRewardConfig
from sepsis_rl.features.splits import SPLIT_NAMES
from sepsis_rl.maze.config import METHODS, Method, OnlineConfig
from sepsis_rl.minigrid.config import METHODS as MINIGRID_METHODS
from sepsis_rl.minigrid.config import Method as MiniGridMethod
from sepsis_rl.minigrid.config import MiniGridOnlineConfig
from sepsis_rl.policy import ALGORITHM_NAMES
from sepsis_rl.reward.config import REWARD_METHODS, PreferenceConfig, RRDConfig

MAX_PATIENTS = 1_000_000  # the most stays of one cohort or rollout: about 60 GB of hourly rows


class CohortConfig(StrictConfig):
    patients: int = pydantic.Field(5000, gt=0, le=MAX_PATIENTS, description="Stays to generate")
    seed: int = pydantic.Field(0, ge=0, description="Same seed, byte-identical cohort")
    out: Path = pydantic.Field(Path("cohort.parquet"), description="Output file, .csv or .parquet")
    format: Literal["hourly", "mimictable"] = pydantic.Field(
        "hourly", description="One row per hour, or per 4-hour bloc"
    )


class SimulateConfig(StrictConfig):
    policy: str = pydantic.Field(
        "physician", description="physician, no-treatment, random, oracle, or a trained policy folder"
    )
    patients: int = pydantic.Field(5000, gt=0, le=MAX_PATIENTS, description="New simulated patients")
    seed: int = pydantic.Field(
        0, ge=0, description="Which new patients (the same seed gives every policy the same ones)"
    )
    gamma: Discount = pydantic.Field(0.99, description="Discount of the terminal +-15 in mean_return")
    device: str = pydantic.Field("cpu", description="Where a trained policy's network runs")


class PreprocessConfig(StrictConfig):
    input: Path | None = pydantic.Field(
        None, description="Cohort file (.csv or .parquet); unset: generate the synthetic cohort."
    )
    format: Literal["hourly", "mimictable"] = pydantic.Field("hourly", description="Layout of --input")
    columns: Path | None = pydantic.Field(None, description=COLUMNS_DESCRIPTION)
    outcome: Literal["died_in_hosp", "mortality_90d"] = pydantic.Field(
        "died_in_hosp", description="Outcome behind `died` and rewards"
    )
    patients: int = pydantic.Field(
        5000, gt=0, description="Synthetic stays to generate when --input is omitted"
    )
    source: Literal["synthetic", "icu-sepsis"] = pydantic.Field(
        "synthetic",
        description="The cohort generated when --input is omitted: our simulator's, or stays logged by "
        "ICU-Sepsis's physicians' policy (the icu-sepsis extra; every stay kept, --min-steps and "
        "--outcome apply to cohorts only)",
    )
    observation_noise: float = pydantic.Field(
        0.0,
        ge=0,
        description="icu-sepsis: SD of the Gaussian noise added to each observed state, in its "
        "features' normalised units (0: each state is its cluster centre)",
    )
    seed: int = pydantic.Field(0, ge=0, description="Split shuffle (and the synthetic cohort)")
    train_fraction: float = pydantic.Field(0.7, gt=0, le=1, description="Share of stays in train")
    val_fraction: float = pydantic.Field(0.1, ge=0, lt=1, description="Share of stays in val")
    test_fraction: float = pydantic.Field(0.2, ge=0, lt=1, description="Share of stays in test")
    min_steps: int = pydantic.Field(
        2, ge=1, description='Stays with fewer 4-hour steps are dropped ("too short")'
    )
    hand_reward: HandRewardConfig = pydantic.Field(
        HandRewardConfig(), description="Eq. 15 constants of reward_hand"
    )
    force: bool = pydantic.Field(
        False,
        description="Preprocess a run that holds reward models, policies or reports: its relabelled "
        "tables are removed, and where the data changes its models are refused until trained again.",
    )

    @pydantic.model_validator(mode="after")
    def _fractions_sum_to_one(self) -> PreprocessConfig:
        total = self.train_fraction + self.val_fraction + self.test_fraction
        if abs(total - 1) > 1e-6:
            raise ValueError(f"train_fraction + val_fraction + test_fraction must be 1, got {total:g}")
        return self


class FitRewardConfig(PresetConfig, PreferenceConfig, RRDConfig):
    """fit-reward: the method, the episodic return and its noise, and the model's fields (flat,
    so one TOML section and the flags set them all; each model takes the fields it knows)."""

    preset_section = "fit_reward"

    method: Literal[REWARD_METHODS] = pydantic.Field(
        "preference", description="the preference transformer (eqs. 6-10) or RRD"
    )
    episodic: Literal["terminal", "hand-sum"] = pydantic.Field(
        "terminal", description="R_ep: the terminal reward, or the clipped sum of reward_hand"
    )
    noise: float = pydantic.Field(0.0, ge=0, description="n of xi ~ Uniform(-n, n) added to training R_ep")
    device: str = pydantic.Field("auto", description="auto, cpu, cuda or cuda:N")
    resume: bool = pydantic.Field(
        False, description="Continue from the last checkpoint of the same settings and data."
    )

    def reward_model_config(self) -> PreferenceConfig | RRDConfig:
        model_class = PreferenceConfig if self.method == "preference" else RRDConfig
        return model_class(**self.model_dump(include=set(model_class.model_fields)))


class RelabelConfig(StrictConfig):
    device: str = pydantic.Field("auto", description="auto, cpu, cuda or cuda:N")


AlgoName = Literal[ALGORITHM_NAMES]  # the registries are the one source of the choices


RewardName = Literal[REWARD_NAMES]


class TrainPolicyConfig(PresetConfig):
    preset_section = "train_policy"

    algo: AlgoName = pydantic.Field("d3qn-ec", description="The learner; d3qn-ec is the paper's.")
    reward: RewardName = pydantic.Field(
        "preference", description="The reward column reward_<name> of the trajectory table to learn from."
    )
    seeds: Seeds = pydantic.Field(
        default=[0],
        min_length=1,
        description="Comma-separated seeds, one policy each, trained together: 0,1,2.",
    )
    steps: int | None = pydantic.Field(
        None,
        gt=0,
        description="Gradient steps (fqi-rf: iterations); unset: the algorithm's default (70,000).",
    )
    device: str = pydantic.Field("auto", description="auto, cpu, cuda or cuda:N")
    compile: Literal["auto", "on", "off"] | None = pydantic.Field(
        None,
        description="torch.compile each gradient step; unset: the algorithm's setting (auto: from 10,000 steps).",
    )
    resume: bool = pydantic.Field(
        False, description="Continue from the last checkpoint of the same settings."
    )
    data: Path | None = pydantic.Field(
        None,
        description="Trajectory table to train on; unset: DIR/data/relabelled/train.parquet (or DIR/data/train.parquet).",
    )
    algo_config: dict[str, Any] = pydantic.Field(
        {}, description="The algorithm's own settings (e.g. mu, cql_alpha, n_trees), by name."
    )
    select: Selector = pydantic.Field(
        "none",
        description="Gradient learners: keep each seed's checkpoint with the best estimate on the val split.",
    )
    keep_checkpoints: bool = pydantic.Field(
        False, description="Also write each checkpoint's policy to <folder>/checkpoints/step-<n>/."
    )
    fqe: FQEConfig = pydantic.Field(
        FQEConfig(),
        description="The fitted Q evaluation of select fqe / wis-fqe ([train_policy.fqe] in TOML).",
    )
    name: str | None = pydantic.Field(
        None,
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$",
        description="Policy folder stem instead of <algo>-<reward> (folders <name>-s<seed>).",
    )

    @classmethod
    def preset_values(cls, values: dict[str, Any]) -> dict[str, Any]:
        """The preset's settings of the algorithm asked for, as its `algo_config`."""
        algo = values.get("algo", cls.model_fields["algo"].default)
        by_algo = ALGO_PRESETS[values.get("preset", "product")]
        return {"algo_config": by_algo[algo]} if algo in by_algo else {}

    @property
    def stem(self) -> str:
        return self.name or f"{self.algo}-{self.reward}"

    @pydantic.field_validator("seeds")
    @classmethod
    def _distinct(cls, seeds: list[int]) -> list[int]:
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds must be distinct, got {seeds}")
        return seeds


class EvaluateConfig(PresetConfig):
    preset_section = "evaluate"

    policies: list[str] = pydantic.Field(
        [], description="Policy folder, name under DIR/policies, or a glob of either (repeatable)."
    )
    name: str = pydantic.Field(
        "default", pattern=r"^[A-Za-z0-9_.+-]+$", description="Report folder DIR/eval/NAME."
    )
    wdr: bool = pydantic.Field(
        True,
        description="WDR, DR and DM with a Q-model (FQE or the policy's own); off: WIS and per-horizon WIS only.",
    )
    eval_reward: Literal["terminal", "hand"] = pydantic.Field(
        "terminal", description="The real reward every value is computed on."
    )
    q_model: Literal["fqe", "own"] = pydantic.Field(
        "fqe", description="Q-hat of WDR: FQE of the evaluated policy on train, or the policy's own Q."
    )
    # mixture: every logged action keeps weight >= eps, so the estimate rests on many stays
    policy_form: Literal["greedy", "softmax", "mixture"] = pydantic.Field(
        "mixture",
        description="The form evaluated and rolled out: greedy, softmax(Q / T) or (1 - eps) greedy + eps pi_b.",
    )
    temperature: float = pydantic.Field(1.0, gt=0, description="softmax form: softmax(Q / temperature).")
    mixture_eps: float = pydantic.Field(
        0.5, ge=0, le=1, description="mixture form: (1 - eps) greedy + eps pi_b."
    )
    clip_stays: bool = pydantic.Field(
        False, description="Clip each stay's estimate to [-15, 15] (the paper's code) before the mean."
    )
    protocol: Literal["ours", "paper"] = pydantic.Field(
        "ours", description="paper: add the paper's WDR (own Q, learned reward, clipped)."
    )
    mortality_map: Literal["linear", "logistic", "bins"] = pydantic.Field(
        "linear", description="Value -> mortality map (bins: the paper's 30 bins)."
    )
    ground_truth: bool = pydantic.Field(
        False,
        description="True mortality: by closed-loop rollout (simulated data), or exact on ICU-Sepsis's "
        "MDP (data from preprocess --source icu-sepsis).",
    )
    ground_truth_patients: int = pydantic.Field(1000, gt=1, description="New simulated patients per rollout.")
    bootstrap: int = pydantic.Field(
        1000, ge=10, description="Patient-level bootstrap resamples per interval."
    )
    pool_seeds: bool = pydantic.Field(
        True,
        description="Folders that differ only by their -s<seed> suffix form one row (mean +- sd over seeds); "
        "off: one row per folder.",
    )
    small_ess_fraction: float = pydantic.Field(
        0.05, gt=0, le=1, description="'Cannot tell' (and a warning) below this ESS share of the test stays."
    )
    behaviour: KNNBehaviourConfig = pydantic.Field(
        KNNBehaviourConfig(), description="The KNN physician policy (k, grid, floor)."
    )
    fqe: FQEConfig = pydantic.Field(FQEConfig(), description="Fitted Q evaluation.")
    fqe_refits: int = pydantic.Field(
        4,
        ge=0,
        description="FQE refits on bootstrap resamples of the training stays, whose spread widens the "
        "intervals of WDR, DR and DM by the Q-model's error (0: the test-stay bootstrap only; else at least 2).",
    )
    headline: Literal[ESTIMATOR_NAMES] = pydantic.Field(
        "wdr", description="The estimator of the headline and the main table (WIS without a Q-model)."
    )
    seed: int = pydantic.Field(
        0, ge=0, description="Bootstrap resamples, FQE initialisation, rollout patients and draws."
    )
    device: str = pydantic.Field("auto", description="KNN search, FQE and policy networks: auto, cpu, cuda.")

    @pydantic.field_validator("fqe_refits")
    @classmethod
    def _refits_give_a_spread(cls, refits: int) -> int:
        if refits == 1:
            raise ValueError("fqe_refits: one refit has no spread; use 0 or at least 2")
        return refits

    @property
    def form(self) -> PolicyForm:
        return PolicyForm(self.policy_form, self.temperature, self.mixture_eps)

    @property
    def estimators(self) -> list[str]:
        """Those reported: the model-based ones only with a Q-model."""
        return [name for name in ESTIMATOR_NAMES if self.wdr or name not in MODEL_ESTIMATORS]

    @property
    def headline_estimator(self) -> str:
        return self.headline if self.wdr or self.headline not in MODEL_ESTIMATORS else "wis"

    @property
    def refits(self) -> int:
        """FQE refits fitted: only where FQE is the Q-model."""
        return self.fqe_refits if self.wdr and self.q_model == "fqe" else 0


FORMAT_SUFFIXES = {"d3rlpy": ".h5", "npz": ".npz", "csv": ".csv"}


class ExportConfig(StrictConfig):
    split: Literal[SPLIT_NAMES] = pydantic.Field("train", description="The split to export.")
    reward: Literal[REWARD_NAMES] = pydantic.Field(
        "terminal", description="The reward column reward_<name> the transitions carry."
    )
    format: Literal[tuple(FORMAT_SUFFIXES)] | None = pydantic.Field(
        None, description="d3rlpy (.h5), npz or csv; unset: from the suffix of --out."
    )
    out: Path = pydantic.Field(description="The file to write.")

    @property
    def resolved_format(self) -> str:
        if self.format is not None:
            return self.format
        by_suffix = {suffix: name for name, suffix in FORMAT_SUFFIXES.items()}
        if self.out.suffix.lower() not in by_suffix:
            raise UserInputError(
                f"--out {self.out}: unknown suffix {self.out.suffix!r}; pass --format or use "
                + ", ".join(f"{suffix} ({name})" for name, suffix in FORMAT_SUFFIXES.items())
            )
        return by_suffix[self.out.suffix.lower()]


class RecommendConfig(StrictConfig):
    policy: Path = pydantic.Field(
        description="Policy folder from train-policy (DIR/policies/<algo>-<reward>-s<seed>)."
    )
    input: Path = pydantic.Field(description="New patients' cohort (.csv or .parquet).")
    format: Literal["hourly", "mimictable"] = pydantic.Field("hourly", description="Layout of --input")
    columns: Path | None = pydantic.Field(None, description=COLUMNS_DESCRIPTION)
    out: Path = pydantic.Field(description="Recommendations file, .csv or .parquet.")
    device: str = pydantic.Field("cpu", description="Where the policy runs")
    behaviour: KNNBehaviourConfig = pydantic.Field(
        KNNBehaviourConfig(),
        description="The run's KNN physician policy, which gives each recommendation's physician probability.",
    )


def methods_or_all(value: Any, methods: tuple[str, ...]) -> Any:
    """An online command's `--method`: a comma list, `all` for every one of `methods`."""
    value = comma_list(value)
    return list(methods) if value == ["all"] else value


def distinct_methods_and_seeds(config: Any) -> Any:
    """An online command's methods and seeds: at least one each, none repeated."""
    if not config.methods or not config.seeds:
        raise ValueError("--method and --seeds need at least one value each")
    if len(set(config.methods)) < len(config.methods) or len(set(config.seeds)) < len(config.seeds):
        raise ValueError("--method and --seeds must not repeat a value")
    return config


def online_workers_field() -> Any:
    return pydantic.Field(
        1,
        ge=1,
        description="runs (method x seed) at once, each in a process of its own with one torch thread",
    )


class MazeConfig(OnlineConfig):
    """maze: which methods and seeds, and the online run's settings (OnlineConfig's fields)."""

    methods: list[Method] = pydantic.Field(
        default_factory=lambda: ["preference"], description="methods to run, comma-separated, or `all`"
    )
    seeds: Seeds = pydantic.Field(
        default_factory=lambda: [0, 1, 2, 3, 4], description="one run per seed (Figure 2: five)"
    )
    workers: int = online_workers_field()

    @pydantic.field_validator("methods", mode="before")
    @classmethod
    def _methods(cls, value: Any) -> Any:
        return methods_or_all(value, METHODS)

    @pydantic.model_validator(mode="after")
    def _not_empty(self) -> MazeConfig:
        return distinct_methods_and_seeds(self)

    def online_config(self) -> OnlineConfig:
        return OnlineConfig(**self.model_dump(include=set(OnlineConfig.model_fields)))


class MiniGridConfig(MiniGridOnlineConfig):
    """minigrid: which methods and seeds, and the online run's settings (MiniGridOnlineConfig's fields)."""

    methods: list[MiniGridMethod] = pydantic.Field(
        default_factory=lambda: ["preference"], description="methods to run, comma-separated, or `all`"
    )
    seeds: Seeds = pydantic.Field(
        default_factory=lambda: [0, 1, 2, 3, 4], description="one run per seed (Table 8: five)"
    )
    workers: int = online_workers_field()

    @pydantic.field_validator("methods", mode="before")
    @classmethod
    def _methods(cls, value: Any) -> Any:
        return methods_or_all(value, MINIGRID_METHODS)

    @pydantic.model_validator(mode="after")
    def _not_empty(self) -> MiniGridConfig:
        return distinct_methods_and_seeds(self)

    def online_config(self) -> MiniGridOnlineConfig:
        return MiniGridOnlineConfig(**self.model_dump(include=set(MiniGridOnlineConfig.model_fields)))


class StatusConfig(StrictConfig):
    """`status` has no settings of its own: it reads `--run`."""
