"""The causal preference transformer and its estimator (paper sections 4.1-4.3, appendix B,
Algorithm 1): global preference labels, P(p_y | s_t, a_t, tau_1:t-1) per step, the trajectory
prediction as the mean of the steps (eq. 8), the loss (eq. 10) on random prefixes with the
minority label favoured by the class weights of eq. 9, and the relabelled reward
r_t = R_ep * P(y | tau_1:t) (eq. 11), also divided by the trajectory's length (a deliberate
deviation, `length_normalised`).

Read top to bottom: config, network, estimator (labels -> training -> prediction -> relabelling).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from torch import nn

from sepsis_rl.reward.batch import TrajectoryBatch, TrajectorySource
from sepsis_rl.reward.config import SELECTION, PreferenceConfig
from sepsis_rl.reward.labels import class_weights, preference_labels
from sepsis_rl.reward.metrics import log_loss, macro_f1
from sepsis_rl.reward.training import fit_with_early_stopping, in_chunks

INFERENCE_CHUNK = 128  # trajectories per forward pass when predicting (small chunks stay in cache)
# Training prefixes up to this many steps are packed into rows (pack_rows); longer ones go in pairs
# (_summed_probabilities_in_pairs). Measured on CPU: packing is 2-5x faster for sepsis stays of 20
# to 64 steps, pairs 1.7-2.5x faster from 256 steps on.
PACKED_UP_TO = 128


class CausalSelfAttention(nn.Module):
    """Multi-head self-attention where token i attends to tokens <= i only, with dropout on the
    attention weights while training. Parameters named and initialised as nn.MultiheadAttention's
    (same weights for the same seed, older state dicts still load), but one
    scaled_dot_product_attention call, without nn.MultiheadAttention's mask handling around it."""

    def __init__(self, width: int, n_heads: int, dropout: float):
        super().__init__()
        self.n_heads, self.dropout = n_heads, dropout
        self.out_proj = nn.Linear(width, width)
        self.in_proj_weight = nn.Parameter(nn.init.xavier_uniform_(torch.empty(3 * width, width)))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * width))
        nn.init.zeros_(self.out_proj.bias)

    def forward(self, tokens: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """mask [N,1,2T,2T] (true: may attend) for packed rows; None: plain causal."""
        n_trajectories, length, width = tokens.shape
        queries, keys, values = (
            part.view(n_trajectories, length, self.n_heads, -1).transpose(
                1, 2
            )  # [N, heads, 2T, width / heads]
            for part in nn.functional.linear(tokens, self.in_proj_weight, self.in_proj_bias).split(
                width, dim=-1
            )
        )
        attended = nn.functional.scaled_dot_product_attention(
            queries,
            keys,
            values,
            attn_mask=mask,
            dropout_p=self.dropout if self.training else 0.0,
            is_causal=mask is None,
        )
        return self.out_proj(attended.transpose(1, 2).reshape(n_trajectories, length, width))


class CausalBlock(nn.Module):
    """One GPT-2-style layer: pre-norm causal self-attention and feed-forward, each added back
    through the residual; dropout on the attention weights and on both residual branches."""

    def __init__(
        self, width: int, n_heads: int, feedforward_dim: int, dropout: float, attention_dropout: float
    ):
        super().__init__()
        self.attention_norm = nn.LayerNorm(width)
        self.attention = CausalSelfAttention(width, n_heads, attention_dropout)
        self.feedforward_norm = nn.LayerNorm(width)
        self.feedforward = nn.Sequential(
            nn.Linear(width, feedforward_dim), nn.ReLU(inplace=True), nn.Linear(feedforward_dim, width)
        )
        self.residual_dropout = nn.Dropout(dropout)

    def forward(self, tokens: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        tokens = tokens + self.residual_dropout(self.attention(self.attention_norm(tokens), mask))
        return tokens + self.residual_dropout(self.feedforward(self.feedforward_norm(tokens)))


class CausalPreferenceTransformer(nn.Module):
    """Tokens s_1, a_1, ..., s_T, a_T through a causal transformer; the output at each a_t token,
    which has seen tau_1:t and nothing later, gives the logits of [good, neutral, bad]."""

    def __init__(self, state_dim: int, action_size: int, discrete: bool, config: PreferenceConfig):
        super().__init__()
        width = config.embed_dim
        self.state_embedding = nn.Sequential(nn.Linear(state_dim, width), nn.LayerNorm(width))
        # a discrete action is a one-hot vector; an embedding table is the same linear layer, indexed
        action_layer = nn.Embedding(action_size, width) if discrete else nn.Linear(action_size, width)
        self.action_embedding = nn.Sequential(action_layer, nn.LayerNorm(width))
        self.position_embedding = nn.Embedding(
            config.max_length, width
        )  # one per step, shared by s_t and a_t
        self.embedding_dropout = nn.Dropout(config.dropout)
        self.blocks = nn.ModuleList(
            CausalBlock(
                width, config.n_heads, config.feedforward_dim, config.dropout, config.attention_dropout
            )
            for _ in range(config.n_layers)
        )
        self.head = nn.Sequential(
            nn.LayerNorm(width), nn.Linear(width, width), nn.ReLU(inplace=True), nn.Linear(width, 3)
        )

    def forward(
        self,
        states: torch.Tensor,
        actions: torch.Tensor,
        positions: torch.Tensor | None = None,
        segments: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """states [N,T,D], actions [N,T] or [N,T,A] -> logits [N,T,3]. Padding after a trajectory's
        end never reaches its real steps: token i attends to tokens <= i only. Rows packed with
        several trajectories give each step's `positions` (its step index) and `segments` (which
        trajectory it is); then a token also attends only within its own trajectory."""
        n_trajectories, length = states.shape[:2]
        position = (
            self.position_embedding.weight[:length]
            if positions is None
            else self.position_embedding(positions)
        )
        state_tokens = self.state_embedding(states) + position
        action_tokens = self.action_embedding(actions) + position
        tokens = torch.stack([state_tokens, action_tokens], dim=2).reshape(n_trajectories, 2 * length, -1)
        tokens = self.embedding_dropout(tokens)
        mask = None
        if segments is not None:
            token_segments = segments.repeat_interleave(2, dim=1)  # s_t and a_t of a step
            causal = torch.ones(2 * length, 2 * length, dtype=torch.bool, device=states.device).tril()
            mask = ((token_segments[:, :, None] == token_segments[:, None, :]) & causal).unsqueeze(1)
        for block in self.blocks:
            tokens = block(tokens, mask)
        return self.head(tokens[:, 1::2])  # the a_t tokens


def pack_rows(lengths: np.ndarray, capacity: int) -> tuple[np.ndarray, np.ndarray]:
    """First-fit decreasing: the row and first column of each sequence of `lengths` in rows of
    `capacity` steps. Random prefixes are mostly short, so packing them halves the padded work."""
    row, start, free = np.empty_like(lengths), np.empty_like(lengths), []
    for i in np.argsort(-lengths, kind="stable"):
        row[i] = next((r for r, space in enumerate(free) if space >= lengths[i]), len(free))
        if row[i] == len(free):
            free.append(capacity)
        start[i] = capacity - free[row[i]]
        free[row[i]] -= lengths[i]
    return row, start


class PreferenceRewardModel:
    """scikit-learn-style estimator on TrajectoryBatch; no file IO (see state_dict)."""

    def __init__(
        self,
        config: PreferenceConfig,
        action_size: int,
        discrete: bool = True,
        device: str | torch.device = "cpu",
    ):
        self.config = config
        self.action_size = action_size  # number of actions (discrete) or action dimension (continuous)
        self.discrete = discrete
        self.device = torch.device(device)
        self.network_: CausalPreferenceTransformer | None = None
        self.optimizer_: torch.optim.Adam | None = None
        self.history_: list[dict[str, float]] = []
        self.best_step_: int | None = None

    # ---- labels (eqs. 6-7) -------------------------------------------------------------
    def labels(self, episodic_return: np.ndarray) -> np.ndarray:
        """Preference labels against the fitted trajectory space [low_, high_]."""
        return preference_labels(episodic_return, self.config.eta1, self.config.eta2, self.low_, self.high_)

    # ---- training (eqs. 8-10, appendix B) -----------------------------------------------
    def fit(
        self,
        batch: TrajectoryBatch,
        episodic_return: np.ndarray,
        val: tuple[TrajectoryBatch, np.ndarray] | None = None,
        progress: Callable[..., None] | None = None,
        on_checkpoint: Callable[[dict], None] | None = None,
        resume_from: dict | None = None,
    ) -> PreferenceRewardModel:
        """Train from scratch on `batch` (its returns span the trajectory space); validate on `val`
        every `eval_every` steps, stop early on `selection_metric` and keep the weights of its best
        value (`best_step_`). Each history row has the class-weighted val loss of eq. 10
        (`val_loss`), the unweighted `val_log_loss` and `val_macro_f1`, all on whole val stays.
        `on_checkpoint(state)` after each validation; `resume_from` such a state continues the fit."""
        self._start(batch)
        episodic_return = np.asarray(episodic_return, dtype=np.float64)
        self.low_, self.high_ = float(episodic_return.min()), float(episodic_return.max())
        train = self._training_data(batch, self.labels(episodic_return))
        validate = None
        if val is not None:
            val_batch, val_return = val
            val_labels = self.labels(val_return)
            validate = lambda: self._validation_metrics(val_batch, val_labels, train["class_weights"])  # noqa: E731
        selected, higher_is_better = SELECTION[self.config.selection_metric]
        self.history_, self.best_step_ = fit_with_early_stopping(
            self.network_,
            lambda n_steps: self._train_steps(train, n_steps),
            validate,
            self.config,
            progress,
            selected,
            higher_is_better,
            sampling=(self.optimizer_, self.rng_),
            on_checkpoint=on_checkpoint,
            resume_from=resume_from,
        )
        return self

    def partial_fit(
        self,
        trajectories: TrajectorySource,
        episodic_return: np.ndarray,
        n_steps: int,
        low: float | None = None,
        high: float | None = None,
    ) -> PreferenceRewardModel:
        """Algorithm 1, online: continue training for `n_steps` on the current replay buffer, with
        labels against its trajectory space [low, high] (default: the returns given). Only the
        trajectories these steps draw are read (`trajectories.subset`): an online store holds
        thousands, padded to its longest."""
        if self.network_ is None:
            self._start(trajectories.subset(np.arange(1)))
        elif self.optimizer_ is None:  # loaded from a state dict: continue from its weights
            self._start_optimiser()
        self._check_length(int(trajectories.lengths.max()))
        episodic_return = np.asarray(episodic_return, dtype=np.float64)
        self.low_ = float(episodic_return.min()) if low is None else float(low)
        self.high_ = float(episodic_return.max()) if high is None else float(high)
        labels = self.labels(episodic_return)
        label_data = self._label_data(labels)
        chosen, prefix_lengths = self._draws(label_data["cumulative_sampling"], trajectories.lengths, n_steps)
        drawn, position_in_drawn = np.unique(chosen, return_inverse=True)
        data = {
            **label_data,
            **self._tensors(trajectories.subset(drawn)),
            "labels": torch.as_tensor(labels[drawn], device=self.device),
        }
        self._train_steps(data, n_steps, (position_in_drawn.reshape(chosen.shape), prefix_lengths))
        return self

    def _start(self, batch: TrajectoryBatch) -> None:
        torch.manual_seed(self.config.seed)
        self.state_dim_ = batch.states.shape[2]
        self.network_ = CausalPreferenceTransformer(
            self.state_dim_, self.action_size, self.discrete, self.config
        )
        self.network_.to(self.device)
        self._start_optimiser()

    def _start_optimiser(self) -> None:
        self.rng_ = np.random.default_rng(self.config.seed)
        self.optimizer_ = torch.optim.Adam(
            self.network_.parameters(), lr=self.config.learning_rate, fused=True
        )

    def _check_length(self, longest: int) -> None:
        if longest > self.config.max_length:
            raise ValueError(f"trajectories of {longest} steps exceed max_length {self.config.max_length}")

    def _training_data(self, batch: TrajectoryBatch, labels: np.ndarray) -> dict:
        self._check_length(batch.max_length)
        return {**self._tensors(batch), **self._label_data(labels), "lengths_numpy": batch.lengths}

    def _label_data(self, labels: np.ndarray) -> dict:
        """eq. 9's class weights, the draws' inverse CDF (Algorithm 1) and eq. 10's loss weights."""
        weights = class_weights(labels, self.config.class_weights)
        sampling = weights[labels] if self.config.sampling == "weighted" else np.ones(len(labels))
        cumulative_sampling = np.cumsum(sampling)
        cumulative_sampling /= cumulative_sampling[
            -1
        ]  # inverse-CDF sampling (searchsorted); ends at exactly 1
        loss_weights = weights if self.config.loss_weights == "class" else np.ones_like(weights)
        return {
            "class_weights": weights,
            "cumulative_sampling": cumulative_sampling,
            "labels": torch.as_tensor(labels, device=self.device),
            "loss_weights": torch.as_tensor(loss_weights, dtype=torch.float32, device=self.device),
        }

    def _tensors(self, batch: TrajectoryBatch) -> dict[str, torch.Tensor]:
        return {
            "states": torch.as_tensor(batch.states, device=self.device),
            "actions": torch.as_tensor(batch.actions, device=self.device),
            "lengths": torch.as_tensor(batch.lengths, device=self.device),
        }

    def _loss(self, data: dict, indices: np.ndarray, prefix_lengths: np.ndarray) -> torch.Tensor:
        """eq. 10 on the prefixes tau_1:n (n = prefix_lengths) of trajectories `indices`."""
        if prefix_lengths.max() > PACKED_UP_TO:
            summed = self._summed_probabilities_in_pairs(data, indices, prefix_lengths)
        else:
            inputs, prefix, step, slot = self._packed_prefixes(data, indices, prefix_lengths)
            step_probabilities = torch.zeros((len(indices), int(prefix_lengths.max()), 3), device=self.device)
            step_probabilities[prefix, step] = torch.softmax(self.network_(**inputs)[slot], dim=-1)
            summed = step_probabilities.sum(dim=1)
        # eq. 8: the prediction for tau_1:n is the mean of its n per-step probabilities
        lengths = torch.as_tensor(prefix_lengths, device=self.device)
        trajectory_probabilities = summed / lengths[:, None]
        labels = data["labels"][torch.as_tensor(indices, device=self.device)]
        probability_of_label = trajectory_probabilities.gather(1, labels[:, None]).squeeze(1)
        # eq. 10: -E[w(y) log P_traj(p_y | tau)], w from eq. 9 (1 with loss_weights "none")
        return -(data["loss_weights"][labels] * torch.log(probability_of_label.clamp_min(1e-12))).mean()

    def _summed_probabilities_in_pairs(
        self, data: dict, indices: np.ndarray, prefix_lengths: np.ndarray
    ) -> torch.Tensor:
        """[H,3] each prefix's per-step probabilities summed, from plain causal passes over the
        prefixes two at a time in order of length (each pair cut to its longer prefix). Packed
        rows need a dense mask, which costs a row's full width squared; without one attention
        skips the masked half, about 2x faster from a few hundred steps on (MiniGrid's 640)."""
        summed = torch.zeros((len(indices), 3), device=self.device)
        by_length = np.argsort(prefix_lengths, kind="stable")
        for pair in in_chunks(len(indices), 2):
            rows = by_length[pair]
            width = int(prefix_lengths[rows].max())
            source = torch.as_tensor(indices[rows], device=self.device)
            probabilities = torch.softmax(
                self.network_(data["states"][source, :width], data["actions"][source, :width]), dim=-1
            )
            real = (
                torch.arange(width, device=self.device)[None, :]
                < torch.as_tensor(prefix_lengths[rows], device=self.device)[:, None]
            )
            summed[torch.as_tensor(rows, device=self.device)] = (probabilities * real[..., None]).sum(dim=1)
        return summed

    def _packed_prefixes(self, data: dict, indices: np.ndarray, prefix_lengths: np.ndarray) -> tuple:
        """The prefixes packed several to a row of the longest one's width (pack_rows): the
        network's inputs, and for each real step its prefix, its step index and its (row, column)
        slot. The network's outputs are those of one prefix a row, from about half the tokens."""
        width = int(prefix_lengths.max())
        row, start = pack_rows(prefix_lengths, width)
        prefix = np.repeat(np.arange(len(indices)), prefix_lengths)
        step = np.arange(len(prefix)) - np.repeat(np.cumsum(prefix_lengths) - prefix_lengths, prefix_lengths)
        slot = (row[prefix], start[prefix] + step)
        positions = np.zeros((row.max() + 1, width), dtype=np.int64)
        positions[slot] = step
        segments = np.full_like(positions, -1)  # -1: padding, a segment of its own
        segments[slot] = prefix
        source, prefix, step, positions, segments, slot_row, slot_column = (
            torch.as_tensor(values, device=self.device)
            for values in (indices[prefix], prefix, step, positions, segments, *slot)
        )
        slot = (slot_row, slot_column)
        inputs = {"positions": positions, "segments": segments}
        for name in ("states", "actions"):
            inputs[name] = data[name].new_zeros((len(positions), width, *data[name].shape[2:]))
            inputs[name][slot] = data[name][source, step]
        return inputs, prefix, step, slot

    def _draws(
        self, cumulative_sampling: np.ndarray, lengths: np.ndarray, n_steps: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """[n_steps, H] trajectories drawn uniformly or by w(y) (`sampling`) and one random prefix
        length n of each, uniform in 1..T (appendix B)."""
        # all steps' draws at once (64 uniforms a step, so n steps in one call or in two draw the same)
        uniforms = self.rng_.random((n_steps, 2, self.config.batch_size))
        chosen = np.searchsorted(cumulative_sampling, uniforms[:, 0], side="right")
        return chosen, 1 + (uniforms[:, 1] * lengths[chosen]).astype(np.int64)

    def _train_steps(
        self, data: dict, n_steps: int, draws: tuple[np.ndarray, np.ndarray] | None = None
    ) -> float:
        """Algorithm 1's inner loop: one Adam step on eq. 10 per step's draws (`_draws` on `data`
        unless given, as indices into `data`)."""
        self.network_.train()
        chosen, prefix_lengths = (
            draws
            if draws is not None
            else self._draws(data["cumulative_sampling"], data["lengths_numpy"], n_steps)
        )
        total = torch.zeros((), device=self.device)
        for step in range(n_steps):
            loss = self._loss(data, chosen[step], prefix_lengths[step])
            self.optimizer_.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer_.step()
            total += loss.detach()  # no .item() per step: on CUDA it would wait for the GPU
        return total.item() / n_steps

    def _validation_metrics(
        self, batch: TrajectoryBatch, labels: np.ndarray, weights: np.ndarray
    ) -> dict[str, float]:
        """eq. 10 with the training class weights, the unweighted log-loss and macro-F1 of the
        trajectory label, from one causal pass over whole validation trajectories, no dropout."""
        probabilities = self.predict_trajectory_proba(batch)
        probability_of_label = np.take_along_axis(probabilities, labels[:, None], axis=1)[:, 0].astype(
            np.float64
        )
        return {
            "val_loss": float(np.mean(-weights[labels] * np.log(np.maximum(probability_of_label, 1e-12)))),
            "val_log_loss": log_loss(labels, probabilities),
            "val_macro_f1": macro_f1(labels, probabilities.argmax(axis=1)),
        }

    # ---- prediction and relabelling (eqs. 8, 11) -----------------------------------------
    @torch.inference_mode()
    def predict_proba(self, batch: TrajectoryBatch) -> np.ndarray:
        """[N,T,3] P(good, neutral, bad | tau_1:t) for every step, one causal pass per trajectory
        (every prefix's prediction at once); 0 on padding."""
        self.network_.eval()
        probabilities = np.zeros((batch.n_trajectories, batch.max_length, 3), dtype=np.float32)
        by_length = np.argsort(batch.lengths, kind="stable")  # chunks of similar length: little padding
        for chunk in in_chunks(batch.n_trajectories, INFERENCE_CHUNK):
            rows = by_length[chunk]
            width = int(batch.lengths[rows].max())
            states = torch.as_tensor(batch.states[rows, :width], device=self.device)
            actions = torch.as_tensor(batch.actions[rows, :width], device=self.device)
            probabilities[rows, :width] = torch.softmax(self.network_(states, actions), dim=-1).cpu().numpy()
        return probabilities * batch.mask[..., None]

    def predict_trajectory_proba(self, batch: TrajectoryBatch) -> np.ndarray:
        """eq. 8 on whole trajectories: [N,3], the mean of the per-step probabilities."""
        return self.predict_proba(batch).sum(axis=1) / batch.lengths[:, None]

    def relabel(self, batch: TrajectoryBatch, episodic_return: np.ndarray) -> np.ndarray:
        """eq. 11: r_t = R_ep * P(y | tau_1:t), y the trajectory's own label; [N,T], 0 on padding.
        The probability is in (0, 1), so r_t has R_ep's sign and |r_t| <= |R_ep|."""
        episodic_return = np.asarray(episodic_return, dtype=np.float64)
        probabilities = self.predict_proba(batch).astype(np.float64)
        probability_of_label = np.take_along_axis(
            probabilities, self.labels(episodic_return)[:, None, None], axis=2
        )[..., 0]
        return episodic_return[:, None] * probability_of_label

    # ---- saving (the pipelines write it with torch.save; load with weights_only=True) ------
    def state_dict(self) -> dict:
        return {
            "config": self.config.model_dump(),
            "action_size": self.action_size,
            "discrete": self.discrete,
            "state_dim": self.state_dim_,
            "low": self.low_,
            "high": self.high_,
            "network": self.network_.state_dict(),
        }

    @classmethod
    def from_state_dict(cls, state: dict, device: str | torch.device = "cpu") -> PreferenceRewardModel:
        model = cls(PreferenceConfig(**state["config"]), state["action_size"], state["discrete"], device)
        model.state_dim_, model.low_, model.high_ = state["state_dim"], state["low"], state["high"]
        model.network_ = CausalPreferenceTransformer(
            model.state_dim_, model.action_size, model.discrete, model.config
        )
        model.network_.load_state_dict(state["network"])
        model.network_.to(model.device)
        return model


def length_normalised(rewards: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """eq. 11's rewards [N,T] divided by each trajectory's length T: a deliberate deviation from the
    paper. Under eq. 11 a trajectory's summed reward grows with T (up to T |R_ep|), so long stays
    dominate the returns a policy learns from; divided by T it is R_ep * P_traj(y | tau) of eq. 8
    on the whole trajectory, in [-|R_ep|, |R_ep|] whatever the length."""
    return rewards / np.asarray(lengths)[:, None]
