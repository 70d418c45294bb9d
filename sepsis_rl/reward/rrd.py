"""RRD, randomized return decomposition (Ren et al., 2022), the baseline of the paper's appendix B:
a reward network r(s, a) fit so that the mean of r over K steps sampled from a trajectory matches
R_ep / T. The unbiased variant subtracts the sampling variance of that mean, s^2 (1 - K/T) / K.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from torch import nn

from sepsis_rl.reward.batch import TrajectoryBatch, TrajectorySource
from sepsis_rl.reward.config import RRDConfig
from sepsis_rl.reward.training import fit_with_early_stopping, in_chunks, sequence_mask

INFERENCE_CHUNK = 4096  # trajectories per forward pass when predicting


def rrd_loss(
    sampled_rewards: torch.Tensor,
    sample_mask: torch.Tensor,
    lengths: torch.Tensor,
    episodic_return: torch.Tensor,
    unbiased: bool,
) -> torch.Tensor:
    """Mean over trajectories of (R_ep / T - mean_K r)^2, less s^2 (1 - K/T) / K when unbiased.

    sampled_rewards, sample_mask: [B, K] the rewards of the sampled steps (mask: which are real);
    lengths: T per trajectory. s^2 is the sample variance of the K rewards (0 when K = 1).
    """
    n_sampled = sample_mask.sum(dim=1).to(sampled_rewards.dtype)
    sample_mean = (sampled_rewards * sample_mask).sum(dim=1) / n_sampled
    squared_error = (episodic_return / lengths - sample_mean) ** 2
    if not unbiased:
        return squared_error.mean()
    deviations = ((sampled_rewards - sample_mean[:, None]) * sample_mask) ** 2
    sample_variance = deviations.sum(dim=1) / (n_sampled - 1).clamp_min(1)
    return (squared_error - sample_variance * (1 - n_sampled / lengths) / n_sampled).mean()


class RewardNetwork(nn.Module):
    """r(s, a): an MLP on the state and the action (one-hot when discrete)."""

    def __init__(self, state_dim: int, action_size: int, discrete: bool, hidden_dim: int):
        super().__init__()
        self.action_size, self.discrete = action_size, discrete
        self.layers = nn.Sequential(
            nn.Linear(state_dim + action_size, hidden_dim),
            nn.ReLU(),
            nn.Linear(hidden_dim, hidden_dim),
            nn.ReLU(),
            nn.Linear(hidden_dim, 1),
        )

    def forward(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """states [..., D], actions [...] or [..., A] -> rewards [...]."""
        if self.discrete:
            actions = nn.functional.one_hot(actions, self.action_size).to(states.dtype)
        return self.layers(torch.cat([states, actions], dim=-1)).squeeze(-1)


class RRDRewardModel:
    """scikit-learn-style estimator on TrajectoryBatch; `unbiased` picks rrd-unbiased."""

    def __init__(
        self,
        config: RRDConfig,
        action_size: int,
        discrete: bool = True,
        unbiased: bool = False,
        device: str | torch.device = "cpu",
    ):
        self.config = config
        self.action_size = action_size  # number of actions (discrete) or action dimension (continuous)
        self.discrete = discrete
        self.unbiased = unbiased
        self.device = torch.device(device)
        self.network_: RewardNetwork | None = None
        self.optimizer_: torch.optim.Adam | None = None
        self.history_: list[dict[str, float]] = []
        self.best_step_: int | None = None

    def fit(
        self,
        batch: TrajectoryBatch,
        episodic_return: np.ndarray,
        val: tuple[TrajectoryBatch, np.ndarray] | None = None,
        progress: Callable[..., None] | None = None,
        on_checkpoint: Callable[[dict], None] | None = None,
        resume_from: dict | None = None,
    ) -> RRDRewardModel:
        """Train from scratch; validate on `val` (all of each trajectory's steps) every
        `eval_every` steps, stop early on that loss (`val_loss`) and keep the weights of its best
        value (`best_step_`). `on_checkpoint(state)` after each validation; `resume_from` such a
        state continues the fit."""
        self._start(batch)
        train = self._tensors(batch, episodic_return)
        validate = None
        if val is not None:
            val_data = self._tensors(*val)
            validate = lambda: {"val_loss": self._validation_loss(val_data)}  # noqa: E731
        self.history_, self.best_step_ = fit_with_early_stopping(
            self.network_,
            lambda n_steps: self._train_steps(train, n_steps),
            validate,
            self.config,
            progress,
            sampling=(self.optimizer_, self.rng_),
            on_checkpoint=on_checkpoint,
            resume_from=resume_from,
        )
        return self

    def partial_fit(
        self, trajectories: TrajectorySource, episodic_return: np.ndarray, n_steps: int
    ) -> RRDRewardModel:
        """Online: continue training for `n_steps` on the current replay buffer. Only the
        trajectories these steps draw are read (`trajectories.subset`)."""
        if self.network_ is None:
            self._start(trajectories.subset(np.arange(1)))
        elif self.optimizer_ is None:  # loaded from a state dict: continue from its weights
            self._start_optimiser()
        chosen = self.rng_.integers(0, len(trajectories.lengths), (n_steps, self.config.batch_size))
        drawn, position_in_drawn = np.unique(chosen, return_inverse=True)
        data = self._tensors(trajectories.subset(drawn), np.asarray(episodic_return)[drawn])
        self._train_steps(data, n_steps, position_in_drawn.reshape(chosen.shape))
        return self

    def _start(self, batch: TrajectoryBatch) -> None:
        torch.manual_seed(self.config.seed)
        self.state_dim_ = batch.states.shape[2]
        self.network_ = RewardNetwork(
            self.state_dim_, self.action_size, self.discrete, self.config.hidden_dim
        )
        self.network_.to(self.device)
        self._start_optimiser()

    def _start_optimiser(self) -> None:
        self.rng_ = np.random.default_rng(self.config.seed)
        self.optimizer_ = torch.optim.Adam(
            self.network_.parameters(), lr=self.config.learning_rate, foreach=True
        )

    def _tensors(self, batch: TrajectoryBatch, episodic_return: np.ndarray) -> dict[str, torch.Tensor]:
        return {
            "states": torch.as_tensor(batch.states, device=self.device),
            "actions": torch.as_tensor(batch.actions, device=self.device),
            "lengths": torch.as_tensor(batch.lengths, device=self.device),
            "returns": torch.tensor(np.asarray(episodic_return, dtype=np.float32), device=self.device),
        }

    def _train_steps(self, data: dict, n_steps: int, chosen: np.ndarray | None = None) -> float:
        """Each step: H trajectories uniformly (the rows of `chosen` where given, as indices into
        `data`), K = min(n_samples, T) of each one's steps without replacement, one Adam step on
        the RRD loss."""
        self.network_.train()
        generator = torch.Generator(device=self.device).manual_seed(int(self.rng_.integers(2**62)))
        total = 0.0
        for step in range(n_steps):
            picked = torch.as_tensor(
                self.rng_.integers(0, len(data["lengths"]), self.config.batch_size)
                if chosen is None
                else chosen[step],
                device=self.device,
            )
            lengths = data["lengths"][picked]
            width = int(lengths.max())
            # a random order of each trajectory's real steps (padding sorts last); its first K are the sample
            keys = torch.rand(len(picked), width, generator=generator, device=self.device)
            keys = keys.masked_fill(~sequence_mask(lengths, width), 2.0)
            n_samples = min(self.config.n_samples, width)
            sampled_steps = keys.argsort(dim=1)[:, :n_samples]
            sample_mask = sequence_mask(lengths.clamp_max(n_samples), n_samples)
            rows = picked[:, None]
            rewards = self.network_(data["states"][rows, sampled_steps], data["actions"][rows, sampled_steps])
            loss = rrd_loss(rewards, sample_mask, lengths, data["returns"][picked], self.unbiased)
            self.optimizer_.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer_.step()
            total += loss.item()
        return total / n_steps

    @torch.no_grad()
    def _validation_loss(self, data: dict) -> float:
        """The loss with every step taken (K = T, where both variants agree)."""
        self.network_.eval()
        rewards = self.network_(data["states"], data["actions"])
        mask = sequence_mask(data["lengths"], rewards.shape[1])
        return rrd_loss(rewards, mask, data["lengths"], data["returns"], unbiased=False).item()

    @torch.no_grad()
    def predict(self, batch: TrajectoryBatch) -> np.ndarray:
        """[N,T] r(s_t, a_t) for every step; 0 on padding."""
        self.network_.eval()
        rewards = np.zeros((batch.n_trajectories, batch.max_length))
        for rows in in_chunks(batch.n_trajectories, INFERENCE_CHUNK):
            states = torch.as_tensor(batch.states[rows], device=self.device)
            actions = torch.as_tensor(batch.actions[rows], device=self.device)
            rewards[rows] = self.network_(states, actions).cpu().numpy()
        return rewards * batch.mask

    def state_dict(self) -> dict:
        return {
            "config": self.config.model_dump(),
            "action_size": self.action_size,
            "discrete": self.discrete,
            "unbiased": self.unbiased,
            "state_dim": self.state_dim_,
            "network": self.network_.state_dict(),
        }

    @classmethod
    def from_state_dict(cls, state: dict, device: str | torch.device = "cpu") -> RRDRewardModel:
        model = cls(
            RRDConfig(**state["config"]), state["action_size"], state["discrete"], state["unbiased"], device
        )
        model.state_dim_ = state["state_dim"]
        model.network_ = RewardNetwork(
            model.state_dim_, model.action_size, model.discrete, model.config.hidden_dim
        )
        model.network_.load_state_dict(state["network"])
        model.network_.to(model.device)
        return model
