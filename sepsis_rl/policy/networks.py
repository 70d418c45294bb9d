"""Networks with a leading seed axis: S independent copies trained by one set of batched kernels.

Every parameter is stacked as [S, ...] and every activation is [S, B, features], so `--seeds 0..9`
runs one `baddbmm` per layer instead of ten small matmuls. Seed s's initial weights come from
its own generator, so they do not depend on which other seeds share the stack.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional


class StackedLinear(nn.Module):
    """S linear layers: x [S, B, in] -> x @ W_s + b_s, initialised as nn.Linear (U(+-1/sqrt(in)))."""

    def __init__(self, generators: list[torch.Generator], in_features: int, out_features: int):
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)
        weight = torch.stack([torch.rand(in_features, out_features, generator=g) for g in generators])
        bias = torch.stack([torch.rand(1, out_features, generator=g) for g in generators])
        self.weight = nn.Parameter((2 * weight - 1) * bound)
        self.bias = nn.Parameter((2 * bias - 1) * bound)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, inputs, self.weight)


class StackedBatchNorm(nn.Module):
    """Batch norm per seed over the batch axis, as nn.BatchNorm1d (momentum 0.1, eps 1e-5).

    The S seeds' features are laid side by side as S * H columns of one native batch_norm call:
    per-column statistics are exactly per-seed, per-feature statistics.
    """

    def __init__(self, n_stacks: int, features: int, momentum: float = 0.1, eps: float = 1e-5):
        super().__init__()
        self.momentum, self.eps = momentum, eps
        self.weight = nn.Parameter(torch.ones(n_stacks, features))
        self.bias = nn.Parameter(torch.zeros(n_stacks, features))
        self.register_buffer("running_mean", torch.zeros(n_stacks, features))
        self.register_buffer("running_var", torch.ones(n_stacks, features))

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        n_stacks, batch, features = inputs.shape
        columns = inputs.transpose(0, 1).reshape(batch, n_stacks * features)
        normalised = functional.batch_norm(
            columns,
            self.running_mean.view(-1),
            self.running_var.view(-1),
            self.weight.view(-1),
            self.bias.view(-1),
            self.training,
            self.momentum,
            self.eps,
        )
        return normalised.view(batch, n_stacks, features).transpose(0, 1)


ACTIVATIONS = {"leaky_relu": functional.leaky_relu, "relu": functional.relu}


class StackedMLP(nn.Module):
    """Hidden layers of Linear -> BatchNorm (unless `batch_norm` is False) -> activation, then a
    linear head of `out_features`."""

    def __init__(
        self,
        generators: list[torch.Generator],
        in_features: int,
        hidden: int,
        n_hidden: int,
        out_features: int,
        batch_norm: bool = True,
        activation: str = "leaky_relu",
    ):
        super().__init__()
        self.linears = nn.ModuleList(
            StackedLinear(generators, in_features if index == 0 else hidden, hidden)
            for index in range(n_hidden)
        )
        self.norms = nn.ModuleList(
            StackedBatchNorm(len(generators), hidden) for _ in range(n_hidden if batch_norm else 0)
        )
        self.activation = ACTIVATIONS[activation]
        self.head = StackedLinear(generators, hidden, out_features)

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        # .forward, not __call__: the hook machinery costs more than these small layers
        hidden = states
        for index, linear in enumerate(self.linears):
            hidden = linear.forward(hidden)
            if self.norms:
                hidden = self.norms[index].forward(hidden)
            hidden = self.activation(hidden)
        return self.head.forward(hidden)


class DuelingQNetwork(nn.Module):
    """Q(s, a) = V(s) + A(s, a) - mean_a' A(s, a') (Wang et al. 2016) on a shared body (StackedMLP).

    The aggregation is linear in the streams [V, A], so it is applied as one fixed matrix
    (`dueling_q` of the identity): the same function and gradient, one op instead of five.
    """

    def __init__(
        self,
        generators: list[torch.Generator],
        state_dim: int,
        n_actions: int,
        hidden: int = 128,
        n_hidden: int = 2,
        batch_norm: bool = True,
        activation: str = "leaky_relu",
    ):
        super().__init__()
        self.streams = StackedMLP(
            generators, state_dim, hidden, n_hidden, 1 + n_actions, batch_norm, activation
        )
        basis = torch.eye(1 + n_actions)
        self.register_buffer("aggregation", dueling_q(basis[:, :1], basis[:, 1:]), persistent=False)

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        return self.streams.forward(states) @ self.aggregation


def dueling_q(value: torch.Tensor, advantage: torch.Tensor) -> torch.Tensor:
    """The dueling aggregation: the mean advantage is removed so V and A are identifiable."""
    return value + advantage - advantage.mean(dim=-1, keepdim=True)


def seed_generators(seeds: list[int]) -> list[torch.Generator]:
    return [torch.Generator().manual_seed(seed) for seed in seeds]
