"""The training loop shared by the gradient learners (d3qn, d3qn-ec, cql, bcq, bc).

A learner holds S stacked seeds (networks.py) and supplies `_build` (networks), `_start` (data
and sampler on the device) and `_update` (one gradient step, metrics per seed). This loop owns
what is the same for all of them: the optimiser, the step counter, the training curve, checkpoints
and resuming, splitting the stack into one policy per seed, and batched prediction.

Resume: a checkpoint holds the networks, the optimiser, the sampler (priorities and numpy RNG
states) and the curve so far, so a resumed run takes exactly the steps an uninterrupted run takes.
"""

from __future__ import annotations

import copy
from typing import Any, Callable

import numpy as np
import pydantic
import torch
from torch import nn
from torch.optim.adam import adam

from sepsis_rl.config import StrictConfig
from sepsis_rl.policy.replay import Transitions
from sepsis_rl.policy.storage import SavedPolicy

PREDICT_CHUNK = 16_384


class GradientConfig(StrictConfig):
    steps: int = pydantic.Field(70_000, gt=0, description="gradient steps (Table 5: 70,000)")
    batch_size: int = pydantic.Field(32, gt=1, description="transitions per gradient step")
    learning_rate: float = pydantic.Field(1e-4, gt=0, description="Adam step size (Table 5: 1e-4)")
    hidden: int = pydantic.Field(128, gt=0, description="units per hidden layer (Table 5: 128)")
    n_hidden: int = pydantic.Field(2, gt=0, description="hidden layers (Linear, BatchNorm, LeakyReLU)")
    log_every: int = pydantic.Field(100, gt=0, description="steps per point of the training curve")
    checkpoint_every: int = pydantic.Field(5_000, ge=0, description="steps between checkpoints, 0 = none")


class GradientLearner(SavedPolicy):
    """Fit S seeds at once; after fit, `split()` gives one single-seed policy per seed."""

    config_class = GradientConfig

    def __init__(self, config: GradientConfig | None = None, seeds: list[int] | tuple[int, ...] = (0,),
                 device: str | torch.device = "cpu"):
        self.config = config if config is not None else self.config_class()
        self.seeds = list(seeds)
        self.device = torch.device(device)
        self.curve_: list[dict[str, float]] = []

    @property
    def seed(self) -> int:
        if len(self.seeds) != 1:
            raise ValueError("a stack of seeds is not one policy: call split() first")
        return self.seeds[0]

    # what a learner supplies -------------------------------------------------------------------
    def _build(self, state_dim: int, n_actions: int) -> None:
        """Create the networks (`_policy_modules()` and any others) on self.device."""
        raise NotImplementedError

    def _policy_modules(self) -> dict[str, nn.Module]:
        """The trained modules a saved policy needs."""
        raise NotImplementedError

    def _start(self, transitions: Transitions) -> None:
        """Put the data on the device and create the sampler; called once per fit (and resume)."""
        raise NotImplementedError

    def _update(self) -> dict[str, torch.Tensor]:
        """One gradient step for all seeds; metrics [S] (tensors, read back only at log points)."""
        raise NotImplementedError

    def _training_modules(self) -> dict[str, nn.Module]:
        return self._policy_modules()

    def _descend(self, loss: torch.Tensor) -> None:
        """One Adam step on the seeds' losses [S]: they share no parameters, so the gradient of the sum
        trains each seed on its own loss. Adam creates its state on its first step; later steps run the
        functional `torch.optim.adam.adam` (the same fused kernel) on that state, which skips
        Optimizer.step's per-call bookkeeping: for these small networks it costs twice the kernel."""
        gradients = list(torch.autograd.grad(loss.sum(), self.parameters_))
        state = [self.optimiser_.state[parameter] for parameter in self.parameters_]
        if not state[0]:
            for parameter, gradient in zip(self.parameters_, gradients):
                parameter.grad = gradient
            self.optimiser_.step()
            for parameter in self.parameters_:
                parameter.grad = None
            return
        group = self.optimiser_.param_groups[0]
        adam(
            self.parameters_, gradients, [s["exp_avg"] for s in state], [s["exp_avg_sq"] for s in state], [],
            [s["step"] for s in state], fused=True, amsgrad=False, beta1=group["betas"][0], beta2=group["betas"][1],
            lr=group["lr"], weight_decay=group["weight_decay"], eps=group["eps"], maximize=False)

    def _sampler_state(self) -> dict[str, Any]:
        return {"rngs": [rng.bit_generator.state for rng in self.rngs_]}

    def _load_sampler_state(self, state: dict[str, Any]) -> None:
        for rng, rng_state in zip(self.rngs_, state["rngs"]):
            rng.bit_generator.state = rng_state

    # the loop ----------------------------------------------------------------------------------
    def fit(self, transitions: Transitions, n_actions: int = 25, progress: Callable[..., None] | None = None,
            on_checkpoint: Callable[[dict[str, Any]], None] | None = None,
            resume_from: dict[str, Any] | None = None) -> "GradientLearner":
        """Train for config.steps; `on_checkpoint(state)` every checkpoint_every steps; resume from a state."""
        config = self.config
        self.state_dim_, self.n_actions = transitions.state_dim, n_actions
        self.rngs_ = [np.random.default_rng(seed) for seed in self.seeds]
        self._build(self.state_dim_, n_actions)
        self.parameters_ = [p for module in self._policy_modules().values() for p in module.parameters()]
        self.optimiser_ = torch.optim.Adam(self.parameters_, lr=config.learning_rate, fused=True)
        self._start(transitions)
        first_step, self.curve_, self.window_ = 0, [], {}
        if resume_from is not None:
            first_step = self._load_training_state(resume_from)
        for step in range(first_step, config.steps):
            for name, value in self._update().items():
                self.window_[name] = self.window_[name] + value if name in self.window_ else value
            done = step + 1
            if done % config.log_every == 0 or done == config.steps:
                self._log(done, done - (done - 1) // config.log_every * config.log_every)
                if progress is not None:
                    last = self.curve_[-len(self.seeds):]
                    progress(done, config.steps, **{name: float(np.mean([row[name] for row in last]))
                                                    for name in last[0] if name not in ("step", "seed")})
            if on_checkpoint is not None and config.checkpoint_every and done % config.checkpoint_every == 0 \
                    and done < config.steps:
                on_checkpoint(self.training_state(done))
        for module in self._training_modules().values():
            module.eval()
        return self

    def _log(self, step: int, n_steps: int) -> None:
        """One curve row per seed: the metrics averaged over the steps since the last row."""
        means = {name: (total / n_steps).cpu().numpy() for name, total in self.window_.items()}
        self.window_ = {}
        for index, seed in enumerate(self.seeds):
            self.curve_.append({"step": step, "seed": seed, **{name: float(v[index]) for name, v in means.items()}})

    def training_state(self, step: int) -> dict[str, Any]:
        """Everything a resumed fit needs (tensors, numbers and strings only: weights_only loads it),
        copied, so that training on does not change a checkpoint held in memory."""
        return copy.deepcopy({
            "step": step, "seeds": self.seeds, "curve": list(self.curve_), "window": dict(self.window_),
            "modules": {name: module.state_dict() for name, module in self._training_modules().items()},
            "optimiser": self.optimiser_.state_dict(), "sampler": self._sampler_state(),
        })

    def _load_training_state(self, state: dict[str, Any]) -> int:
        if list(state["seeds"]) != self.seeds:
            raise ValueError(f"checkpoint is for seeds {state['seeds']}, not {self.seeds}")
        for name, module in self._training_modules().items():
            module.load_state_dict(state["modules"][name])
        self.optimiser_.load_state_dict(state["optimiser"])
        self._load_sampler_state(state["sampler"])
        self.curve_ = list(state["curve"])
        self.window_ = {name: value.to(self.device) for name, value in state["window"].items()}
        return int(state["step"])

    # one policy per seed -----------------------------------------------------------------------
    def split(self) -> list["GradientLearner"]:
        """One single-seed policy per stacked seed, sharing nothing with the stack."""
        stacked = self.weights()
        policies = []
        for index, seed in enumerate(self.seeds):
            weights = {name: tensor[index:index + 1].clone() for name, tensor in stacked.items()}
            policy = self.from_weights(self.config, seed, self.state_dim_, self.n_actions, weights, self.device)
            policy.curve_ = [row for row in self.curve_ if row["seed"] == seed]
            policies.append(policy)
        return policies

    def weights(self) -> dict[str, torch.Tensor]:
        return {f"{name}.{key}": tensor for name, module in self._policy_modules().items()
                for key, tensor in module.state_dict().items()}

    @classmethod
    def from_weights(cls, config: Any, seed: int, state_dim: int, n_actions: int,
                     weights: dict[str, torch.Tensor], device: str | torch.device = "cpu") -> "GradientLearner":
        policy = cls(config, seeds=[seed], device=device)
        policy.state_dim_, policy.n_actions = state_dim, n_actions
        policy._build(state_dim, n_actions)
        for name, module in policy._policy_modules().items():
            prefix = f"{name}."
            module.load_state_dict({key[len(prefix):]: value for key, value in weights.items()
                                    if key.startswith(prefix)})
            module.eval()
        return policy

    @torch.no_grad()
    def _predict(self, module: nn.Module, states: np.ndarray) -> np.ndarray:
        """module(states) for a single-seed policy, in eval mode, in chunks: [N, outputs] float64."""
        if len(self.seeds) != 1:
            raise ValueError("a stack of seeds is not one policy: call split() first")
        module.eval()
        states = np.asarray(states, dtype=np.float32)
        if states.ndim != 2 or states.shape[1] != self.state_dim_:
            raise ValueError(f"states must be [N, {self.state_dim_}], got {list(states.shape)}")
        outputs = [module(torch.tensor(states[start:start + PREDICT_CHUNK], device=self.device)[None])[0]
                   for start in range(0, len(states), PREDICT_CHUNK)]
        if not outputs:
            return np.zeros((0, self.n_actions))
        return torch.cat(outputs).double().cpu().numpy()

