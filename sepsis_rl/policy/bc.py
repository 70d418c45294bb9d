"""Behaviour cloning of the physicians: the reference policy pi(a | s) = softmax(f(s)), fitted by
cross-entropy on uniformly sampled (s, a) pairs. It has no Q-function (`q_values` is None)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional

from sepsis_rl.data.views import Transitions
from sepsis_rl.policy.networks import StackedMLP, seed_generators
from sepsis_rl.policy.storage import softmax
from sepsis_rl.policy.trainer import GradientConfig, GradientLearner, StepOutput, Tensors


class BCConfig(GradientConfig):
    pass


class BehaviourCloning(GradientLearner):
    algo = "bc"
    config_class = BCConfig

    def _build(self, state_dim: int, n_actions: int) -> None:
        config = self.config
        self.classifier = StackedMLP(
            seed_generators(self.seeds), state_dim, config.hidden, config.n_hidden, n_actions
        ).to(self.device)

    def _policy_modules(self) -> dict[str, nn.Module]:
        return {"classifier": self.classifier}

    def _start(self, transitions: Transitions) -> None:
        self.states_ = torch.tensor(transitions.states, device=self.device)
        self.actions_ = torch.tensor(transitions.actions, device=self.device)
        self.classifier.train()

    def _sample(self) -> tuple[Tensors, None]:
        size = len(self.actions_)
        indices = np.stack([rng.integers(0, size, self.config.batch_size) for rng in self.rngs_])
        return {"index": torch.from_numpy(indices).to(self.device)}, None

    def _loss(self, batch: Tensors) -> StepOutput:
        index = batch["index"]
        logits, actions = self.classifier(self.states_[index]), self.actions_[index]
        cross_entropy = functional.cross_entropy(logits.flatten(0, 1), actions.flatten(), reduction="none")
        loss = cross_entropy.view(actions.shape).mean(dim=1)
        accuracy = (logits.detach().argmax(dim=-1) == actions).float().mean(dim=1)
        return loss, {"accuracy": accuracy}, {}

    def q_values(self, states: np.ndarray) -> None:
        return None

    def action_probabilities(self, states: np.ndarray, temperature: float = 1.0) -> np.ndarray:
        """softmax(logits / temperature): temperature 1 gives the fitted physician probabilities."""
        return softmax(self._predict(self.classifier, states), temperature)

    def greedy_action(self, states: np.ndarray) -> np.ndarray:
        return np.argmax(self._predict(self.classifier, states), axis=1).astype(np.int64)
