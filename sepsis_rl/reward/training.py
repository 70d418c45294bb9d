"""What the preference model and RRD share: the training config and the loop that validates every
`eval_every` steps, stops early on one validation metric and keeps the weights of its best value."""

from __future__ import annotations

import copy
import math
from typing import Callable

import pydantic
import torch
from torch import nn

from sepsis_rl.config import StrictConfig


class RewardTrainingConfig(StrictConfig):
    """Optimisation settings common to every learned reward model (paper Table 5)."""

    steps: int = pydantic.Field(30_000, gt=0, description="gradient steps (Table 5: 30,000)")
    batch_size: int = pydantic.Field(
        32, gt=0, description="trajectories per gradient step (H of Algorithm 1)"
    )
    learning_rate: float = pydantic.Field(1e-3, gt=0, description="Adam learning rate (Table 5)")
    eval_every: int = pydantic.Field(500, gt=0, description="steps between validations")
    patience: int = pydantic.Field(10, gt=0, description="validations without improvement before stopping")
    seed: int = pydantic.Field(0, ge=0, description="seeds the initial weights, sampling and dropout")


def fit_with_early_stopping(
    network: nn.Module,
    train_steps: Callable[[int], float],
    validate: Callable[[], dict[str, float]] | None,
    config: RewardTrainingConfig,
    progress: Callable[..., None] | None = None,
    selected: str = "val_loss",
    higher_is_better: bool = False,
) -> tuple[list[dict[str, float]], int]:
    """Run `train_steps(n) -> mean training loss` in chunks of `eval_every`; after each chunk take
    the validation metrics `validate() -> {name: value}`, stop after `patience` chunks without a new
    best `selected` metric and restore the weights of its best value (the first, on ties; a NaN
    never counts as better). Without validation it trains all `steps`.

    Returns one history row per chunk (step, train_loss and the validation metrics) and the step
    whose weights the network ends with."""
    history: list[dict[str, float]] = []
    best_value = -math.inf if higher_is_better else math.inf
    best_weights, best_step, chunks_since_best = None, 0, 0
    done = 0
    while done < config.steps:
        chunk = min(config.eval_every, config.steps - done)
        train_loss = train_steps(chunk)
        done += chunk
        row = {"step": done, "train_loss": train_loss}
        if validate is not None:
            row.update(validate())
            value = row[selected]
            if (value > best_value) if higher_is_better else (value < best_value):
                best_value, best_step, chunks_since_best = value, done, 0
                best_weights = copy.deepcopy(network.state_dict())
            else:
                chunks_since_best += 1
        history.append(row)
        if progress is not None:
            progress(done, config.steps, loss=train_loss, **({selected: row[selected]} if validate else {}))
        if chunks_since_best >= config.patience:
            break
    if best_weights is None:  # no validation, or never a number: the last weights
        return history, done
    network.load_state_dict(best_weights)
    return history, best_step


def in_chunks(n_items: int, chunk_size: int) -> list[slice]:
    """Slices covering 0..n_items in order, for inference over large batches."""
    return [slice(start, min(start + chunk_size, n_items)) for start in range(0, n_items, chunk_size)]


def sequence_mask(lengths: torch.Tensor, width: int) -> torch.Tensor:
    """[N, width] bool, true on the first `lengths[i]` positions of row i."""
    return torch.arange(width, device=lengths.device)[None, :] < lengths[:, None]
