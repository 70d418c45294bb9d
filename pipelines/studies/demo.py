"""`demo`: the whole pipeline on the synthetic cohort, one stage after another, ending in a report.

preprocess (generates the simulated cohort) -> fit-reward (the preference transformer) -> relabel
-> train-policy d3qn-ec with each reward of `rewards` (the preference reward and the hand-designed
one) -> evaluate with WDR and the simulator's ground truth. Each stage is the same function its
command calls, with its section of the demo's TOML (pipelines/configs/demo.toml, or
demo_quick.toml for `--quick`), so every artifact and manifest entry is what the commands write.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pydantic

from pipelines.run.artifacts import RunFolder
from pipelines.stages.config import (
    EvaluateConfig,
    FitRewardConfig,
    PreprocessConfig,
    RelabelConfig,
    RewardName,
    TrainPolicyConfig,
)
from pipelines.stages.evaluate import run_evaluate
from pipelines.stages.fit_reward import run_fit_reward
from pipelines.stages.preprocess import run_preprocess
from pipelines.stages.relabel import run_relabel
from pipelines.stages.train_policy import policy_name, run_train_policy
from sepsis_rl.config import StrictConfig

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
DEMO_CONFIG = CONFIGS / "demo.toml"
QUICK_CONFIG = CONFIGS / "demo_quick.toml"


class DemoConfig(StrictConfig):
    preprocess: PreprocessConfig = (
        PreprocessConfig()
    )  # the synthetic cohort (input is ignored: always simulated)
    fit_reward: FitRewardConfig = FitRewardConfig()  # the reward model behind reward_preference
    relabel: RelabelConfig = RelabelConfig()
    train_policy: TrainPolicyConfig = TrainPolicyConfig()  # trained once per reward of `rewards`
    rewards: list[RewardName] = pydantic.Field(
        default=["preference", "hand"], min_length=1
    )  # one policy set each
    evaluate: EvaluateConfig = EvaluateConfig(ground_truth=True)  # its `policies` are the demo's own
    seed: int | None = pydantic.Field(
        None, ge=0
    )  # given: the seed of every stage (and the policies' first seed)
    device: str | None = None  # given: the device of every stage


def run_demo(config: DemoConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    """Run every stage into `run`; return the evaluation's summary (with the report path last)."""
    given = {"device": config.device} if config.device is not None else {}
    seeded = {**given, **({"seed": config.seed} if config.seed is not None else {})}
    # force: the demo makes every later stage again, so a demo run is replaced whole
    preprocess = config.preprocess.model_copy(update={"input": None, "force": True, **_only(seeded, "seed")})
    run_preprocess(preprocess, run, quiet)
    run_fit_reward(config.fit_reward.model_copy(update=seeded), run, quiet)
    run_relabel(config.relabel.model_copy(update=given), run, quiet)
    seeds = (
        config.train_policy.seeds
        if config.seed is None
        else [config.seed + index for index in range(len(config.train_policy.seeds))]
    )
    policies = []
    for reward in config.rewards:
        train = config.train_policy.model_copy(update={"reward": reward, "seeds": seeds, **given})
        run_train_policy(train, run, quiet)
        policies += [policy_name(train.stem, seed) for seed in seeds]
    evaluate = config.evaluate.model_copy(update={"policies": policies, **seeded})
    return run_evaluate(evaluate, run, quiet)


def _only(values: dict[str, Any], *keys: str) -> dict[str, Any]:
    return {key: value for key, value in values.items() if key in keys}
