"""The settings of the evaluation core: the KNN physician policy and fitted Q evaluation. Apart
from the code they configure, so that the stages' config models and the CLI's help import no
torch or scikit-learn."""

from __future__ import annotations

from typing import Literal

import pydantic

from sepsis_rl.actions import N_ACTIONS
from sepsis_rl.config import StrictConfig

PAPER_N_NEIGHBORS = 300  # appendix D.3


class KNNBehaviourConfig(StrictConfig):
    n_neighbors: int | Literal["auto"] = pydantic.Field(
        "auto",
        description="k, the neighbours counted per state; auto: the grid's best validation log-likelihood "
        "(the paper: 300)",
    )
    n_neighbors_grid: list[int] = pydantic.Field(
        [25, 50, 100, 200, 300, 500], min_length=1, description="the k tried when n_neighbors is auto"
    )
    probability_floor: float = pydantic.Field(
        1e-3,
        gt=0,
        lt=1.0 / N_ACTIONS,
        description="pi_b(a|s) is raised to at least this, then renormalised; bounds each ratio near 1/floor",
    )
    query_block: int = pydantic.Field(5000, gt=0, description="states per neighbour query (bounds memory)")

    @pydantic.field_validator("n_neighbors")
    @classmethod
    def _positive_k(cls, value: int | str) -> int | str:
        if isinstance(value, int) and value < 1:
            raise ValueError("must be >= 1 or 'auto'")
        return value

    @pydantic.field_validator("n_neighbors_grid")
    @classmethod
    def _positive_grid(cls, value: list[int]) -> list[int]:
        if min(value) < 1:
            raise ValueError("every k must be >= 1")
        return sorted(set(value))


class FQEConfig(StrictConfig):
    n_iterations: int = pydantic.Field(
        24, gt=0, description="fitted iterations (>= the longest stay in steps)"
    )
    steps_per_iteration: int = pydantic.Field(
        300, gt=0, description="minibatch gradient steps per regression"
    )
    hidden: int = pydantic.Field(64, gt=0, description="width of the two hidden layers")
    batch_size: int = pydantic.Field(1024, gt=0, description="transitions per gradient step")
    learning_rate: float = pydantic.Field(1e-3, gt=0, description="Adam step size")


Selector = Literal["none", "wis", "fqe", "wis-fqe"]


# The estimators by name, importable without the trajectory table and estimator code so that
# evaluate's config lists them; estimators.ESTIMATORS maps each to its function.
ESTIMATOR_NAMES = ("wis", "per_horizon_wis", "wdr", "dr", "dm")
MODEL_ESTIMATORS = ("wdr", "dr", "dm")  # those that read Q-hat / V-hat
