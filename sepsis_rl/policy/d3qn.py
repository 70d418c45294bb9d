"""D3QN: dueling double DQN with prioritised replay (Raghu et al. 2017), offline.

    Q(s, a)  = V(s) + A(s, a) - mean_a' A(s, a')                       dueling head (networks.py)
    y        = r + gamma (1 - done) Q_target(s', argmax_a' Q(s', a'))  double-DQN target
    loss     = mean_i w_i (y_i - Q(s_i, a_i))^2                         w_i: importance weights
             + lambda sum_i max(|Q(s_i, a_i)| - Q_max, 0)               Table 5's regularisation
    theta'  <- (1 - tau) theta' + tau theta                              soft target, every step

Q(s, .) and the online Q(s', .) that picks a* come from one pass of the online network over the
batch's s and s' rows together (the s' rows detached): one forward, one set of batch-norm
statistics. The target network also runs on batch statistics, so only the online network's
running statistics are ever used (for prediction). Variants (d3qn-ec, cql, bcq) override
`_extra_loss` or `_next_actions` only.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pydantic
import torch
from torch import nn
from torch.nn import functional

from sepsis_rl.policy.networks import DuelingQNetwork, seed_generators
from sepsis_rl.policy.replay import PrioritisedReplay, Transitions
from sepsis_rl.policy.trainer import GradientConfig, GradientLearner, StepOutput, Tensors


class D3QNConfig(GradientConfig):
    gamma: float = pydantic.Field(0.99, gt=0, le=1, description="discount factor")
    tau: float = pydantic.Field(0.001, gt=0, le=1, description="soft target update rate, every step")
    priority_alpha: float = pydantic.Field(0.6, ge=0, description="prioritisation exponent alpha")
    priority_beta: float = pydantic.Field(0.9, ge=0, le=1, description="importance-weight exponent beta")
    priority_eps: float = pydantic.Field(0.01, gt=0, description="added to |TD| so no priority is 0")
    reg_lambda: float = pydantic.Field(5.0, ge=0, description="weight of the penalty on |Q| above q_max")
    q_max: float | None = pydantic.Field(
        None, gt=0, description="Q bound of the penalty; None: 4/3 of the largest |discounted return| in the data")


# Table 5's bound is 20 for rewards of +-15: 4/3 of the largest return. Relabelled rewards (eq. 11 gives
# every step up to R_ep) have returns many times larger, and a fixed 20 would penalise their true Q-values.
Q_BOUND_PER_RETURN = 20.0 / 15.0


def double_dqn_target(rewards: torch.Tensor, dones: torch.Tensor, next_q_online: torch.Tensor,
                      next_q_target: torch.Tensor, gamma: float,
                      next_actions: torch.Tensor | None = None) -> torch.Tensor:
    """y = r + gamma (1 - done) Q_target(s', a*), a* = argmax Q_online(s') unless given."""
    if next_actions is None:
        next_actions = next_q_online.argmax(dim=-1, keepdim=True)
    return rewards + gamma * (1.0 - dones) * next_q_target.gather(-1, next_actions).squeeze(-1)


def q_bound_penalty(q_taken: torch.Tensor, q_max: float) -> torch.Tensor:
    """sum_i max(|Q(s_i, a_i)| - Q_max, 0) per seed: keeps offline Q-values in the reward's range.
    (|softshrink(q, Q_max)| is exactly max(|q| - Q_max, 0).)"""
    return functional.softshrink(q_taken, q_max).abs().sum(dim=-1)


class D3QN(GradientLearner):
    algo = "d3qn"
    config_class = D3QNConfig

    def _build(self, state_dim: int, n_actions: int) -> None:
        config = self.config
        self.online = DuelingQNetwork(seed_generators(self.seeds), state_dim, n_actions, config.hidden,
                                      config.n_hidden).to(self.device)
        self.target = copy.deepcopy(self.online)

    def _policy_modules(self) -> dict[str, nn.Module]:
        return {"online": self.online}

    def _training_modules(self) -> dict[str, nn.Module]:
        return {**self._policy_modules(), "target": self.target}

    def _start(self, transitions: Transitions) -> None:
        config = self.config
        # one row gather per step each: (s, s') side by side, and (r, done) side by side
        self.state_pairs_ = torch.from_numpy(np.stack([transitions.states, transitions.next_states], axis=1))
        self.rewards_dones_ = torch.from_numpy(np.stack([transitions.rewards, transitions.dones], axis=1))
        self.actions_ = torch.from_numpy(transitions.actions.copy())
        for name in ("state_pairs_", "rewards_dones_", "actions_"):
            setattr(self, name, getattr(self, name).to(self.device))
        largest_return = float(np.abs(transitions.discounted_returns(config.gamma)).max())
        self.q_bound_ = config.q_max if config.q_max is not None else Q_BOUND_PER_RETURN * largest_return
        self.replay_ = PrioritisedReplay(len(transitions), self.rngs_, config.priority_alpha,
                                         config.priority_beta, config.priority_eps)
        self.online_parameters_ = list(self.online.parameters())
        self.target_parameters_ = list(self.target.parameters())
        self.online.train()
        self.target.train()

    def _sampler_state(self) -> dict[str, Any]:
        state = self.replay_.state_dict()
        return {"priorities": torch.from_numpy(state["priorities"]), "rngs": state["rngs"]}

    def _load_sampler_state(self, state: dict[str, Any]) -> None:
        self.replay_.load_state_dict({"priorities": state["priorities"].cpu().numpy(), "rngs": state["rngs"]})

    def _sample(self) -> tuple[Tensors, np.ndarray]:
        indices, weights = self.replay_.sample(self.config.batch_size)
        return {"index": torch.from_numpy(indices).to(self.device),
                "weights": torch.from_numpy(weights).to(self.device)}, indices

    def _loss(self, batch: Tensors) -> StepOutput:
        config = self.config
        index, weights = batch["index"], batch["weights"]
        n_seeds, size = index.shape
        rows = index.view(-1)
        pairs = self.state_pairs_.index_select(0, rows).view(n_seeds, 2 * size, -1)  # s_0, s'_0, s_1, s'_1, ...
        actions = self.actions_.index_select(0, rows).view(n_seeds, size)
        rewards, dones = self.rewards_dones_.index_select(0, rows).view(n_seeds, size, 2).unbind(-1)
        states, next_states = pairs[:, 0::2], pairs[:, 1::2]

        q_both = self.online(pairs)  # one pass over s and s', one set of batch-norm statistics
        q, next_q_online = q_both[:, 0::2], q_both[:, 1::2].detach()
        with torch.no_grad():
            next_q_target = self.target(next_states)
            next_actions = self._next_actions(next_q_online, next_states)
            y = double_dqn_target(rewards, dones, next_q_online, next_q_target, config.gamma, next_actions)
        q_taken = q.gather(-1, actions[..., None]).squeeze(-1)
        td_error = y - q_taken
        loss = (weights * td_error.pow(2)).mean(dim=1) + config.reg_lambda * q_bound_penalty(q_taken, self.q_bound_)
        extra = self._extra_loss(q, q_taken, states, actions, index)
        if extra is not None:
            loss = loss + extra
        return loss, {"mean_q": q_taken.detach().mean(dim=1)}, {"td_error": td_error.detach()}

    def _after_descent(self) -> None:
        torch._foreach_lerp_(self.target_parameters_, self.online_parameters_, self.config.tau)

    def _after_step(self, indices: np.ndarray, feedback: Tensors) -> None:
        self.replay_.update(indices, feedback["td_error"].cpu().numpy())

    def _next_actions(self, next_q_online: torch.Tensor, next_states: torch.Tensor) -> torch.Tensor | None:
        """The action a* of the target (None: argmax of the online Q); bcq restricts it."""
        return None

    def _extra_loss(self, q: torch.Tensor, q_taken: torch.Tensor, states: torch.Tensor, actions: torch.Tensor,
                    index: torch.Tensor) -> torch.Tensor | None:
        """A variant's additional loss per seed [S] (None: plain d3qn)."""
        return None

    def q_values(self, states: np.ndarray) -> np.ndarray:
        return self._predict(self.online, states)
