"""What the preference model and RRD share: the training config and the loop that validates every
`eval_every` steps, stops early on one validation metric and keeps the weights of its best value,
checkpointing after each validation so that a killed fit can be resumed."""

from __future__ import annotations

import copy
import math
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from sepsis_rl.reward.config import RewardTrainingConfig


def fit_with_early_stopping(
    network: nn.Module,
    train_steps: Callable[[int], float],
    validate: Callable[[], dict[str, float]] | None,
    config: RewardTrainingConfig,
    progress: Callable[..., None] | None = None,
    selected: str = "val_loss",
    higher_is_better: bool = False,
    sampling: tuple[torch.optim.Optimizer, np.random.Generator] | None = None,
    on_checkpoint: Callable[[dict[str, Any]], None] | None = None,
    resume_from: dict[str, Any] | None = None,
) -> tuple[list[dict[str, float]], int]:
    """Run `train_steps(n) -> mean training loss` in chunks of `eval_every`; after each chunk take
    the validation metrics `validate() -> {name: value}`, stop after `patience` chunks without a new
    best `selected` metric and restore the weights of its best value (the first, on ties; a NaN
    never counts as better). Without validation it trains all `steps`.

    `on_checkpoint(state)` after each chunk gets everything a resumed fit needs: the loop, the
    network, and `sampling`'s optimiser and numpy generator with torch's random state (dropout);
    from `resume_from` (such a state) the fit ends exactly as an uninterrupted one.

    Returns one history row per chunk (step, train_loss and the validation metrics) and the step
    whose weights the network ends with."""
    loop = {
        "done": 0,
        "history": [],
        "best_value": -math.inf if higher_is_better else math.inf,
        "best_step": 0,
        "best_weights": None,
        "chunks_since_best": 0,
    }
    if resume_from is not None:
        loop = _load_loop_state(resume_from, network, sampling)
    history = loop["history"]
    while loop["done"] < config.steps and loop["chunks_since_best"] < config.patience:
        chunk = min(config.eval_every, config.steps - loop["done"])
        train_loss = train_steps(chunk)
        loop["done"] += chunk
        row = {"step": loop["done"], "train_loss": train_loss}
        if validate is not None:
            row.update(validate())
            value = row[selected]
            if (value > loop["best_value"]) if higher_is_better else (value < loop["best_value"]):
                loop.update(best_value=value, best_step=loop["done"], chunks_since_best=0)
                loop["best_weights"] = copy.deepcopy(network.state_dict())
            else:
                loop["chunks_since_best"] += 1
        history.append(row)
        if progress is not None:
            progress(
                loop["done"], config.steps, loss=train_loss, **({selected: row[selected]} if validate else {})
            )
        if on_checkpoint is not None:
            on_checkpoint(_loop_state(loop, network, sampling))
    if loop["best_weights"] is None:  # no validation, or never a number: the last weights
        return history, loop["done"]
    network.load_state_dict(loop["best_weights"])
    return history, loop["best_step"]


def _loop_state(
    loop: dict[str, Any],
    network: nn.Module,
    sampling: tuple[torch.optim.Optimizer, np.random.Generator] | None,
) -> dict[str, Any]:
    """A copy of the loop and the training state (tensors, numbers and strings: weights_only loads it)."""
    state = {**loop, "network": network.state_dict(), "torch_rng": torch.get_rng_state()}
    if torch.cuda.is_initialized():
        state["cuda_rng"] = torch.cuda.get_rng_state_all()
    if sampling is not None:
        optimiser, rng = sampling
        state.update(optimiser=optimiser.state_dict(), rng=rng.bit_generator.state)
    return copy.deepcopy(state)


def _load_loop_state(
    state: dict[str, Any],
    network: nn.Module,
    sampling: tuple[torch.optim.Optimizer, np.random.Generator] | None,
) -> dict[str, Any]:
    network.load_state_dict(state["network"])
    torch.set_rng_state(state["torch_rng"].cpu())
    if "cuda_rng" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([rng_state.cpu() for rng_state in state["cuda_rng"]])
    if sampling is not None:
        optimiser, rng = sampling
        optimiser.load_state_dict(state["optimiser"])
        rng.bit_generator.state = state["rng"]
    loop_keys = ("done", "history", "best_value", "best_step", "best_weights", "chunks_since_best")
    return {key: copy.deepcopy(state[key]) for key in loop_keys}


def in_chunks(n_items: int, chunk_size: int) -> list[slice]:
    """Slices covering 0..n_items in order, for inference over large batches."""
    return [slice(start, min(start + chunk_size, n_items)) for start in range(0, n_items, chunk_size)]


def sequence_mask(lengths: torch.Tensor, width: int) -> torch.Tensor:
    """[N, width] bool, true on the first `lengths[i]` positions of row i."""
    return torch.arange(width, device=lengths.device)[None, :] < lengths[:, None]
