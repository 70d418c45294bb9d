"""Fitted Q evaluation (FQE) of an evaluation policy pi_e on the training split.

Q-hat^{pi_e} for the model terms of WDR (eq. 14), learned from the logged transitions alone
(Le et al., 2019): each iteration k regresses Q_{k+1}(s_t, a_t) onto the fixed target
    y_t = r_t + gamma * (1 - done_t) * sum_a pi_e(a | s_{t+1}) Q_k(s_{t+1}, a),
so after k iterations Q_k has propagated the outcome reward k steps back; with stays of at most
18 steps, `n_iterations` must be at least that. The network is warm-started from Q_k, so each
regression needs only a few hundred steps. Rewards are divided by their largest magnitude while
fitting (and Q multiplied back), so the same learning rate suits +-15 and +-1 rewards.

Refitting on `resampled_rows` (a bootstrap resample of the training stays) with another seed gives
the spread of Q-hat over draws of the data and of the fit, the model's error that
`sepsis_rl.evaluation.bootstrap.with_model_error` adds to an estimate's interval.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
import torch
from torch import nn

from sepsis_rl.evaluation.config import FQEConfig
from sepsis_rl.evaluation.estimators import GAMMA
from sepsis_rl.runtime import resolve_device


class FittedQEvaluation:
    """`fit(transitions, pi_e of every next state)` then `q_values(states)` -> [N, n_actions]."""

    def __init__(
        self, config: FQEConfig | None = None, seed: int = 0, device: str = "cpu", gamma: float = GAMMA
    ) -> None:
        self.config = config or FQEConfig()
        self.gamma = gamma  # discount of the evaluated return (the estimators' 0.99)
        self.seed = seed  # network initialisation and minibatch order
        self.device = device  # cpu, cuda or auto

    def fit(
        self,
        states: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        done: np.ndarray,
        policy_probabilities: np.ndarray,
        progress: Callable[..., None] | None = None,
    ) -> FittedQEvaluation:
        """Rows are the training steps sorted by stay, then step; row t + 1 is s_{t+1} unless done_t.

        `policy_probabilities` [rows, n_actions] is pi_e(. | s) of every row, so the next-state
        expectation of row t reads row t + 1.
        """
        config = self.config
        device = resolve_device(self.device)
        # two streams of one seed, torch's global generator left alone: the initial weights and the
        # minibatch draws
        weights = torch.Generator().manual_seed(self.seed)
        generator = torch.Generator().manual_seed(self.seed)
        n_rows, n_states = states.shape
        n_actions = policy_probabilities.shape[1]
        self.network_ = nn.Sequential(
            seeded_linear(n_states, config.hidden, weights),
            nn.ReLU(),
            seeded_linear(config.hidden, config.hidden, weights),
            nn.ReLU(),
            seeded_linear(config.hidden, n_actions, weights),
        ).to(device)
        optimiser = torch.optim.Adam(self.network_.parameters(), lr=config.learning_rate)

        states_t = torch.tensor(states, dtype=torch.float32, device=device)
        actions_t = torch.tensor(actions, dtype=torch.int64, device=device)
        self.reward_scale_ = float(np.abs(rewards).max()) or 1.0
        rewards_t = torch.tensor(rewards / self.reward_scale_, dtype=torch.float32, device=device)
        done_t = torch.tensor(done, dtype=torch.bool, device=device)
        # the next row's pi_e, zero on terminal rows (no bootstrap after the end of a stay)
        next_probabilities = torch.zeros((n_rows, n_actions), dtype=torch.float32, device=device)
        next_probabilities[:-1] = torch.as_tensor(
            policy_probabilities[1:], dtype=torch.float32, device=device
        )
        next_probabilities[done_t] = 0.0

        for iteration in range(config.n_iterations):
            with torch.no_grad():
                q_all = self.network_(states_t)
                next_value = torch.zeros(n_rows, device=device)
                next_value[:-1] = (next_probabilities[:-1] * q_all[1:]).sum(dim=1)
                target = rewards_t + self.gamma * next_value  # next_value is 0 where done
            for _ in range(config.steps_per_iteration):
                batch = torch.randint(n_rows, (config.batch_size,), generator=generator).to(device)
                q_taken = self.network_(states_t[batch]).gather(1, actions_t[batch, None]).squeeze(1)
                loss = nn.functional.mse_loss(q_taken, target[batch])
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
            if progress is not None:
                progress(iteration + 1, config.n_iterations, loss=loss.item())
        return self

    def q_values(self, states: np.ndarray) -> np.ndarray:
        """Q-hat^{pi_e}(s, .) as [N, n_actions] float64."""
        device = next(self.network_.parameters()).device
        with torch.no_grad():
            q = self.network_(torch.tensor(states, dtype=torch.float32, device=device))
        return q.cpu().numpy().astype(np.float64) * self.reward_scale_


def seeded_linear(inputs: int, outputs: int, generator: torch.Generator) -> nn.Linear:
    """nn.Linear with torch's default initialisation (kaiming-uniform weight, uniform bias in
    +-1/sqrt(inputs)) drawn from `generator`: the numbers torch's global generator seeded alike gives."""
    layer = torch.nn.utils.skip_init(nn.Linear, inputs, outputs)  # no draw from the global generator
    with torch.no_grad():
        nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=generator)
        bound = 1 / math.sqrt(inputs)
        nn.init.uniform_(layer.bias, -bound, bound, generator=generator)
    return layer


def resampled_rows(lengths: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Row indices of a bootstrap resample of stays (`lengths` [N] steps each, rows grouped by stay):
    N stays drawn with replacement, each kept whole and in step order, so row t + 1 of the resample
    is still s_{t+1} unless done_t, as `fit` reads it."""
    lengths = np.asarray(lengths, dtype=np.int64)
    starts = np.cumsum(lengths) - lengths
    chosen = rng.integers(0, len(lengths), size=len(lengths))
    drawn = lengths[chosen]
    step = np.arange(drawn.sum()) - np.repeat(np.cumsum(drawn) - drawn, drawn)  # position within its stay
    return np.repeat(starts[chosen], drawn) + step
