"""MoE: a kernel expert and a d3qn expert, gated per state by how well the data cover it
(Peng et al. 2018, "Improving sepsis treatment strategies by combining deep and kernel-based
reinforcement learning", AMIA).

    N_k(s)    = the k nearest training states of s                 the KNN physician's search
    w_j       = eps + (G_j - min G) / (max G - min G)               neighbour j's outcome, in (0, 1]
    K(s, a)   = (1/k) sum_{j in N_k(s), a_j = a} w_j                kernel expert: outcome-weighted actions
    d_k(s)    = distance from s to its k-th neighbour
    pi(s)     = argmax_a K(s, a)                      if d_k(s) < threshold   (well covered)
                the d3qn expert's greedy action       otherwise

G_j is the discounted return from neighbour j's step under the reward being trained on (gamma of the
d3qn expert), so with the terminal reward a survivor's action weighs about 1 and a death's about
eps: the kernel acts as the physicians who treated similar patients and whose patients did well.
The d3qn expert is this module's base class (d3qn.py, all its options and defaults), trained by the
one trainer loop with stacked seeds; the kernel and the gate do not depend on the seed.

Where we follow Peng et al.: two experts, a neighbour-based one from the logged actions weighted by
their outcomes and a deep one, switched per state by the neighbours' distance, the kernel where the
patient is well covered. Where we do not (or the source is silent):
- The neighbours are found in the normalised state, by the KNN physician's search
  (sepsis_rl/neighbours.py), not in a learned embedding of the history; the deep expert is d3qn on
  the state, not on a recurrent autoencoder's embedding.
- k = 300 (`n_neighbors`, the paper's KNN physician), and the outcome weight is the rescaled return.
- The threshold: Peng et al. tune the gate by off-policy value. Here it is the `kernel_share`
  quantile of the val states' distances to their k-th neighbour (default 0.5: the better-covered
  half of the val states goes to the kernel expert), a coverage criterion that needs no estimator
  whose variance would choose it; `gate_threshold` fixes it instead (no val split needed).

`q_values` is None: the mixture has no Q-function of its own, and the d3qn expert's Q is not the
value of the mixture (on kernel states it does not pick the mixture's action), so own-Q WDR, the
paper protocol and the Q diagnostics would misstate it; evaluate with FQE (its default), which fits
the mixture's own Q. `action_probabilities(T)`: the kernel's K(s, .)^(1/T), normalised, on kernel
states, the d3qn expert's softmax(Q / T) over its allowed actions elsewhere. The kernel (training
states, actions, outcome weights) and the threshold are saved in weights.pt with the d3qn expert.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from typing import Any, Callable

import numpy as np
import pydantic
import torch

from sepsis_rl.data.views import Transitions
from sepsis_rl.errors import ParameterError
from sepsis_rl.neighbours import NeighbourSearch
from sepsis_rl.policy.d3qn import D3QN, D3QNConfig
from sepsis_rl.policy.storage import softmax
from sepsis_rl.policy.support import restrict

KERNEL_NEIGHBORS = 300  # the paper's KNN physician's k (appendix D.3)
QUERY_BLOCK = 5000  # states per neighbour query (bounds memory), as the KNN physician's
OUTCOME_FLOOR = 1e-3  # eps: the worst outcome still counts a little, so K ranks by counts where all died
SCORE_CACHE_SIZE = 4  # query sets whose K(s, .) are kept (evaluate asks each several times)


def _digest(*arrays: np.ndarray) -> str:
    digest = hashlib.blake2b(digest_size=16)
    for array in arrays:
        digest.update(str((array.dtype, array.shape)).encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


class MoEConfig(D3QNConfig):
    n_neighbors: int = pydantic.Field(
        KERNEL_NEIGHBORS,
        gt=0,
        description="kernel expert: training neighbours per state (the paper's KNN: 300)",
    )
    gate_threshold: float | None = pydantic.Field(
        None,
        ge=0,
        allow_inf_nan=False,
        description="the kernel expert acts where the distance to the k-th neighbour is below this; "
        "unset: chosen on val by kernel_share",
    )
    kernel_share: float = pydantic.Field(
        0.5,
        ge=0,
        le=1,
        description="the threshold is the distance below which this share of the val states falls "
        "(0: d3qn expert only, 1: kernel expert only)",
    )


def outcome_weights(returns: np.ndarray) -> np.ndarray:
    """w = eps + the returns rescaled to [0, 1] over the training rows (all 1 + eps if they are equal)."""
    low, high = float(returns.min()), float(returns.max())
    scaled = (returns - low) / (high - low) if high > low else np.ones_like(returns)
    return OUTCOME_FLOOR + scaled


def gate_threshold(val_distances: np.ndarray, kernel_share: float) -> float:
    """The distance below which `kernel_share` of the val states fall: 0 and inf at the ends."""
    if kernel_share == 0:
        return 0.0
    if kernel_share == 1 or len(val_distances) == 0:
        return float("inf")
    return float(np.quantile(val_distances, kernel_share))


class KernelExpert:
    """K(s, a) of the k nearest training states, by the KNN physician's neighbour search
    (sepsis_rl/neighbours.py), counted as its action counts are but weighted by outcome.

    The kernel does not depend on the seed, and evaluate asks every seed's policy (each loaded with
    a kernel of its own) for the same states several times (FQE's targets, the greedy actions,
    the allowed ones): `scores` keeps the last SCORE_CACHE_SIZE answers in one cache shared by
    every kernel with the same training data, read-only, so each search is made once."""

    _cache: OrderedDict[tuple[str, str, int, int], tuple[np.ndarray, np.ndarray]] = OrderedDict()

    def __init__(self, n_neighbors: int, device: str | torch.device = "cpu"):
        self.n_neighbors = n_neighbors
        self.device = torch.device(device)

    def fit(self, states: np.ndarray, actions: np.ndarray, weights: np.ndarray) -> "KernelExpert":
        self.states_ = np.asarray(states, dtype=np.float32)
        self.actions_ = np.asarray(actions, dtype=np.int64)
        self.weights_ = np.asarray(weights, dtype=np.float32)
        self.search_ = NeighbourSearch(self.states_, self.device)
        self.digest_ = _digest(self.states_, self.actions_, self.weights_)
        return self

    def scores(self, states: np.ndarray, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
        """K(s, .) as [N, n_actions] float64 and the distance to the k-th neighbour, [N] (read-only
        arrays: they may be another caller's too)."""
        states = np.asarray(states, dtype=np.float32)
        key = (self.digest_, _digest(states), self.n_neighbors, n_actions)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        answer = self._search(states, n_actions)
        for array in answer:
            array.setflags(write=False)
        self._cache[key] = answer
        while len(self._cache) > SCORE_CACHE_SIZE:
            self._cache.popitem(last=False)
        return answer

    def _search(self, states: np.ndarray, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
        scores, distances = [np.zeros((0, n_actions))], [np.zeros(0)]
        for start in range(0, len(states), QUERY_BLOCK):
            block = states[start : start + QUERY_BLOCK]
            neighbours = self.search_.nearest(block, self.n_neighbors)
            # one bincount over (row, action) pairs, as the KNN physician's counts
            flat = np.arange(len(block))[:, None] * n_actions + self.actions_[neighbours]
            summed = np.bincount(
                flat.ravel(), weights=self.weights_[neighbours].ravel(), minlength=len(block) * n_actions
            )
            scores.append(summed.reshape(-1, n_actions) / self.n_neighbors)
            distances.append(self.search_.distances(block, neighbours[:, -1]))
        return np.concatenate(scores), np.concatenate(distances)


class MoE(D3QN):
    algo = "moe"
    config_class = MoEConfig

    def fit(
        self,
        transitions: Transitions,
        n_actions: int = 25,
        progress: Callable[..., None] | None = None,
        on_checkpoint: Callable[[dict[str, Any]], None] | None = None,
        resume_from: dict[str, Any] | None = None,
        validation: Transitions | None = None,
    ) -> "MoE":
        """The kernel expert on `transitions`, the gate's threshold on `validation` (the val split;
        not needed with `gate_threshold`), then the d3qn expert."""
        config = self.config
        if config.n_neighbors > len(transitions):
            raise ParameterError(
                "n_neighbors", f"k = {config.n_neighbors} is more than the {len(transitions)} training states"
            )
        if config.gate_threshold is None and validation is None:
            raise ParameterError(
                "gate_threshold", "unset, and no val split to choose it on (kernel_share): give one"
            )
        weights = outcome_weights(transitions.discounted_returns(config.gamma))
        self.kernel_ = KernelExpert(config.n_neighbors, self.device).fit(
            transitions.states, transitions.actions, weights
        )
        self.threshold_ = config.gate_threshold
        if validation is not None:
            _, distances = self.kernel_.scores(validation.states, n_actions)
            if self.threshold_ is None:
                self.threshold_ = gate_threshold(distances, config.kernel_share)
            summary = {
                "gate_threshold": self.threshold_,
                "val_kernel_share": float((distances < self.threshold_).mean()),
            }
            self.validation_ = {seed: summary for seed in self.seeds}
        return super().fit(transitions, n_actions, progress, on_checkpoint, resume_from)

    def weights(self) -> dict[str, torch.Tensor]:
        """The d3qn expert's, then the kernel's and the threshold with a seed axis (views, not copies,
        in a stack) so that `split()` gives each seed its own."""
        n_seeds = len(self.seeds)
        kernel = {
            "kernel.states": torch.tensor(self.kernel_.states_),
            "kernel.actions": torch.tensor(self.kernel_.actions_),
            "kernel.outcome_weights": torch.tensor(self.kernel_.weights_),
            "gate.threshold": torch.tensor(self.threshold_, dtype=torch.float64),
        }
        return {
            **super().weights(),
            **{name: tensor.expand(n_seeds, *tensor.shape) for name, tensor in kernel.items()},
        }

    @classmethod
    def from_weights(cls, config, seed, state_dim, n_actions, weights, device="cpu") -> "MoE":
        policy = super().from_weights(config, seed, state_dim, n_actions, weights, device)
        policy.kernel_ = KernelExpert(config.n_neighbors, device).fit(
            weights["kernel.states"][0].numpy(),
            weights["kernel.actions"][0].numpy(),
            weights["kernel.outcome_weights"][0].numpy(),
        )
        policy.threshold_ = float(weights["gate.threshold"][0])
        return policy

    def _experts(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """K(s, .) [N, n_actions] and the gate, bool [N]: True where the kernel expert acts."""
        if len(self.seeds) != 1:
            raise ValueError("a stack of seeds is not one policy: call split() first")
        scores, distances = self.kernel_.scores(states, self.n_actions)
        return scores, distances < self.threshold_

    def expert_q_values(self, states: np.ndarray) -> np.ndarray:
        """The d3qn expert's Q(s, .), over every action (`q_values` of the mixture is None)."""
        return super().q_values(states)

    def q_values(self, states: np.ndarray) -> None:
        return None

    def allowed_actions(self, states: np.ndarray) -> np.ndarray:
        """The kernel's actions (taken by a neighbour) where it acts, the d3qn expert's elsewhere."""
        states = np.asarray(states, dtype=np.float32)
        scores, kernel = self._experts(states)
        allowed = scores > 0
        expert = super().allowed_actions(states[~kernel])
        allowed[~kernel] = True if expert is None else expert
        return allowed

    def greedy_action(self, states: np.ndarray) -> np.ndarray:
        states = np.asarray(states, dtype=np.float32)
        scores, kernel = self._experts(states)
        actions = np.argmax(scores, axis=1).astype(np.int64)
        if (~kernel).any():
            rest = states[~kernel]
            actions[~kernel] = np.argmax(
                restrict(self.expert_q_values(rest), super().allowed_actions(rest)), axis=1
            )
        return actions

    def action_probabilities(self, states: np.ndarray, temperature: float = 1.0) -> np.ndarray:
        if temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        states = np.asarray(states, dtype=np.float32)
        scores, kernel = self._experts(states)
        tempered = (scores / scores.max(axis=1, keepdims=True)) ** (1.0 / temperature)
        probabilities = tempered / tempered.sum(axis=1, keepdims=True)
        if (~kernel).any():
            rest = states[~kernel]
            probabilities[~kernel] = softmax(
                restrict(self.expert_q_values(rest), super().allowed_actions(rest)), temperature
            )
        return probabilities
