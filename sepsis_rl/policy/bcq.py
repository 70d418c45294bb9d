"""Discrete BCQ (Fujimoto et al. 2019): d3qn whose actions are restricted to those the physicians
plausibly take. An imitation network G(a | s) is trained by cross-entropy beside the Q-network;
an action is allowed where G(a | s) / max_a' G(a' | s) >= threshold (0.3), both in the target

    y = r + gamma (1 - done) Q_target(s', argmax_{a' allowed at s'} Q(s', a'))

and in the greedy policy. The loss adds CE(G(s), a) + 0.01 mean(logits^2) (the original's penalty).
"""

from __future__ import annotations

import math

import numpy as np
import pydantic
import torch
from torch import nn
from torch.nn import functional

from sepsis_rl.policy.d3qn import D3QN, D3QNConfig
from sepsis_rl.policy.networks import StackedMLP, seed_generators
from sepsis_rl.policy.storage import softmax

LOGIT_PENALTY = 0.01


class BCQConfig(D3QNConfig):
    threshold: float = pydantic.Field(0.3, ge=0, le=1, description="allowed if G(a|s) / max G(.|s) >= this")


def allowed_actions(logits: torch.Tensor, threshold: float) -> torch.Tensor:
    """G(a | s) / max_a' G(a' | s) >= threshold, from the imitation logits (ratios of softmax = exp of differences)."""
    return (logits - logits.max(dim=-1, keepdim=True).values) >= math.log(threshold) if threshold > 0 \
        else torch.ones_like(logits, dtype=torch.bool)


class BCQ(D3QN):
    algo = "bcq"
    config_class = BCQConfig

    def _build(self, state_dim: int, n_actions: int) -> None:
        super()._build(state_dim, n_actions)
        # a generator per seed offset from the Q-network's, so the two networks start differently
        generators = seed_generators([seed + 1_000_003 for seed in self.seeds])
        self.imitation = StackedMLP(generators, state_dim, self.config.hidden, self.config.n_hidden,
                                    n_actions).to(self.device)

    def _policy_modules(self) -> dict[str, nn.Module]:
        return {"online": self.online, "imitation": self.imitation}

    def _start(self, transitions) -> None:
        super()._start(transitions)
        self.imitation.train()

    def _next_actions(self, next_q_online, next_states):
        allowed = allowed_actions(self.imitation(next_states), self.config.threshold)
        return next_q_online.masked_fill(~allowed, -torch.inf).argmax(dim=-1, keepdim=True)

    def _extra_loss(self, q, q_taken, states, actions, index):
        logits = self.imitation(states)
        cross_entropy = functional.cross_entropy(logits.flatten(0, 1), actions.flatten(), reduction="none")
        return cross_entropy.view(actions.shape).mean(dim=1) + LOGIT_PENALTY * logits.pow(2).mean(dim=(1, 2))

    def _allowed(self, states: np.ndarray) -> np.ndarray:
        return allowed_actions(torch.from_numpy(self._predict(self.imitation, states)), self.config.threshold).numpy()

    def action_probabilities(self, states: np.ndarray, temperature: float = 1.0) -> np.ndarray:
        """softmax(Q / temperature) over the allowed actions; 0 elsewhere."""
        return softmax(np.where(self._allowed(states), self.q_values(states), -np.inf), temperature)

    def greedy_action(self, states: np.ndarray) -> np.ndarray:
        return np.argmax(np.where(self._allowed(states), self.q_values(states), -np.inf), axis=1).astype(np.int64)
