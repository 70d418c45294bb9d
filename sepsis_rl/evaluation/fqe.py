"""Fitted Q evaluation (FQE) of evaluation policies pi_e on the training split, many fits at once.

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

Every fit is a member of one stacked network (the trainer's `StackedLinear`, sepsis_rl/policy/
networks.py): the fits of several policies and their refits run as one set of batched kernels.
A member has its own initial weights and minibatch draws (its own generators), its own training
rows and its own reward scale; its loss's gradient reaches only its own parameters and Adam is
elementwise, so a member's fit does not depend on which other members share the stack. One fit
alone is a stack of one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch
from torch.nn import functional

from sepsis_rl.evaluation.config import FQEConfig
from sepsis_rl.evaluation.estimators import GAMMA
from sepsis_rl.policy.networks import StackedLinear
from sepsis_rl.runtime import resolve_device


@dataclass(frozen=True)
class FQEMember:
    """One fit of a stack: pi_e of policy `policy` (an index into the fit's probability arrays),
    regressed on the training rows `rows` (all of them, or a resample of whole stays) from `seed`
    (its initial weights and its minibatch order)."""

    policy: int
    rows: np.ndarray
    seed: int


class FittedQEvaluation:
    """`fit(transitions, pi_e of every row per policy, members)` then `q_values(states)` ->
    [members, N, n_actions]."""

    def __init__(self, config: FQEConfig | None = None, device: str = "cpu", gamma: float = GAMMA) -> None:
        self.config = config or FQEConfig()
        self.gamma = gamma  # discount of the evaluated return (the estimators' 0.99)
        self.device = device  # cpu, cuda or auto

    def fit(
        self,
        states: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        done: np.ndarray,
        policy_probabilities: Sequence[np.ndarray],
        members: Sequence[FQEMember],
        progress: Callable[..., None] | None = None,
    ) -> FittedQEvaluation:
        """Rows are the training steps sorted by stay, then step; row t + 1 is s_{t+1} unless done_t.

        `policy_probabilities[p]` [rows, n_actions] is policy p's pi_e(. | s) of every row, so the
        next-state expectation of row t reads row t + 1. A member's `rows` index these rows, each
        stay whole and in step order, so the target of a row is the same in every resample that
        holds it: the targets are computed once per member over all rows.
        """
        config = self.config
        device = resolve_device(self.device)
        # two streams of one seed per member, torch's global generator left alone: the initial
        # weights and the minibatch draws
        weights = [torch.Generator().manual_seed(member.seed) for member in members]
        draws = [torch.Generator().manual_seed(member.seed) for member in members]
        n_rows, n_states = states.shape
        n_actions = policy_probabilities[0].shape[1]
        self.layers_ = [
            StackedLinear(weights, n_states, config.hidden).to(device),
            StackedLinear(weights, config.hidden, config.hidden).to(device),
            StackedLinear(weights, config.hidden, n_actions).to(device),
        ]
        optimiser = StackAdam(
            [parameter for layer in self.layers_ for parameter in layer.parameters()], config.learning_rate
        )

        states_t = torch.tensor(states, dtype=torch.float32, device=device)
        actions_t = torch.tensor(actions, dtype=torch.int64, device=device)
        self.reward_scales_ = np.array(
            [float(np.abs(rewards[member.rows]).max()) or 1.0 for member in members]
        )
        scaled_rewards = torch.tensor(
            rewards[None, :] / self.reward_scales_[:, None], dtype=torch.float32, device=device
        )
        done_t = torch.tensor(done, dtype=torch.bool, device=device)
        # each policy's pi_e of the next row, zero on terminal rows (no bootstrap after a stay's end)
        next_probabilities = []
        for probabilities in policy_probabilities:
            following = torch.zeros((n_rows, n_actions), dtype=torch.float32, device=device)
            following[:-1] = torch.as_tensor(probabilities[1:], dtype=torch.float32, device=device)
            following[done_t] = 0.0
            next_probabilities.append(following)
        member_rows = [torch.as_tensor(member.rows, dtype=torch.int64, device=device) for member in members]

        for iteration in range(config.n_iterations):
            with torch.no_grad():
                next_value = torch.zeros((len(members), n_rows), device=device)
                for index, member in enumerate(members):
                    q_all = self._member_q(index, states_t)
                    next_value[index, :-1] = (next_probabilities[member.policy][:-1] * q_all[1:]).sum(dim=1)
                target = scaled_rewards + self.gamma * next_value  # next_value is 0 where done
            # every step's minibatch of every member, drawn from the member's own generator
            batches = torch.stack(
                [
                    rows[
                        torch.randint(
                            len(rows), (config.steps_per_iteration, config.batch_size), generator=draw
                        ).to(device)
                    ]
                    for rows, draw in zip(member_rows, draws)
                ]
            )  # [members, steps, batch] indices of training rows
            for step in range(config.steps_per_iteration):
                batch = batches[:, step]
                q_taken = self._forward(states_t[batch]).gather(2, actions_t[batch][..., None]).squeeze(2)
                # each member's mean, summed: the gradient of member m's loss reaches only its parameters
                loss = ((q_taken - target.gather(1, batch)) ** 2).mean(dim=1)
                optimiser.zero_grad()
                loss.sum().backward()
                optimiser.step()
            if progress is not None:
                progress(iteration + 1, config.n_iterations, loss=loss.mean().item())
        return self

    def _forward(self, states: torch.Tensor) -> torch.Tensor:
        """Every member's Q of its own states [members, B, n_states] -> [members, B, n_actions]."""
        first, second, head = self.layers_
        return head.forward(functional.relu(second.forward(functional.relu(first.forward(states)))))

    def _member_q(self, index: int, states: torch.Tensor) -> torch.Tensor:
        """Member `index`'s Q of `states` [N, n_states] -> [N, n_actions]."""
        hidden = states
        for depth, layer in enumerate(self.layers_):
            hidden = torch.addmm(layer.bias[index], hidden, layer.weight[index])
            if depth < len(self.layers_) - 1:
                hidden = functional.relu(hidden)
        return hidden

    def q_values(self, states: np.ndarray) -> np.ndarray:
        """Q-hat^{pi_e}(s, .) of every member as [members, N, n_actions] float64."""
        device = self.layers_[0].weight.device
        states_t = torch.tensor(states, dtype=torch.float32, device=device)
        with torch.no_grad():
            q = torch.stack([self._member_q(index, states_t) for index in range(len(self.reward_scales_))])
        return q.cpu().numpy().astype(np.float64) * self.reward_scales_[:, None, None]


class StackAdam:
    """Adam (Kingma and Ba, 2015; torch's defaults: betas 0.9, 0.999, eps 1e-8) written as operations
    that each round once per element. torch's fused and compound kernels (Adam's, addcmul's) round a
    tensor's last few elements, those past its last full vector, by another path than the rest,
    and which elements those are depends on the stack's size; with one rounding per operation a
    member's update is the same wherever its elements lie in the stacked tensor."""

    def __init__(self, parameters: list[torch.Tensor], learning_rate: float) -> None:
        self.parameters, self.learning_rate = parameters, learning_rate
        self.betas, self.eps = (0.9, 0.999), 1e-8
        self.first = [torch.zeros_like(parameter) for parameter in parameters]
        self.second = [torch.zeros_like(parameter) for parameter in parameters]
        self.steps = 0

    def zero_grad(self) -> None:
        for parameter in self.parameters:
            parameter.grad = None

    @torch.no_grad()
    def step(self) -> None:
        self.steps += 1
        beta1, beta2 = self.betas
        step_size = self.learning_rate / (1 - beta1**self.steps)
        second_correction = 1 - beta2**self.steps
        for parameter, first, second in zip(self.parameters, self.first, self.second):
            gradient = parameter.grad
            first.mul_(beta1).add_(gradient * (1 - beta1))
            second.mul_(beta2).add_(gradient * gradient * (1 - beta2))
            denominator = (second / second_correction).sqrt_().add_(self.eps)
            parameter.sub_(first * step_size / denominator)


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
