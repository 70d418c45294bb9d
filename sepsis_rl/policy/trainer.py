"""The training loop shared by the gradient learners (d3qn, d3qn-ec, cql, bcq, bc).

A learner holds S stacked seeds (networks.py) and supplies `_build` (networks), `_start` (data
and sampler on the device), `_sample` (a batch), `_loss` (loss and metrics per seed, pure torch),
and optionally `_after_descent` (e.g. the soft target update) and `_after_step` (e.g. new replay
priorities). This loop owns what is the same for all of them: the optimiser, the step counter, the
training curve, checkpoints and resuming, compiling, splitting the stack into one policy per seed,
and batched prediction.

Compiling: loss, backward, Adam and `_after_descent` run as one torch.compile'd graph (the gradient
through `torch.func.grad`, so the backward is compiled too). These networks are small, and an eager
step is mostly the fixed cost of ~150 separate kernels; fused, a step costs about half. Eager, Adam
is torch's fused kernel; compiled, it is `_adam_in_graph` (the same update, fed its bias
corrections). The compile itself takes ~20 s on a fresh machine (~1 s once inductor has cached the
kernels on disk), so `compile="auto"` compiles from 10,000 steps on. Where torch.compile cannot run
(no C++ compiler, an unsupported device) the loop warns once and steps eagerly; the two agree to
float rounding, not bit for bit, and each is deterministic.

Resume: a checkpoint holds the networks, the optimiser, the sampler (priorities and numpy RNG
states) and the curve so far, so a resumed run takes exactly the steps an uninterrupted run takes.
"""

from __future__ import annotations

import copy
import math
import warnings
from typing import Any, Callable, Literal

import numpy as np
import pydantic
import torch
from torch import nn
from torch.optim.adam import adam

from sepsis_rl.config import StrictConfig
from sepsis_rl.policy.replay import Transitions
from sepsis_rl.policy.storage import SavedPolicy

PREDICT_CHUNK = 16_384
Tensors = dict[str, torch.Tensor]
StepOutput = tuple[torch.Tensor, Tensors, Tensors]  # loss [S], metrics {name: [S]}, feedback for _after_step
ADAM_BETAS, ADAM_EPS = (0.9, 0.999), 1e-8  # torch's defaults; the step size is the config's
COMPILE_FROM_STEPS = 10_000  # compile="auto": below this the ~10 s compile costs more than it saves


class GradientConfig(StrictConfig):
    steps: int = pydantic.Field(70_000, gt=0, description="gradient steps (Table 5: 70,000)")
    batch_size: int = pydantic.Field(32, gt=1, description="transitions per gradient step")
    learning_rate: float = pydantic.Field(1e-4, gt=0, description="Adam step size (Table 5: 1e-4)")
    hidden: int = pydantic.Field(128, gt=0, description="units per hidden layer (Table 5: 128)")
    n_hidden: int = pydantic.Field(2, gt=0, description="hidden layers (Linear, BatchNorm, LeakyReLU)")
    log_every: int = pydantic.Field(100, gt=0, description="steps per point of the training curve")
    checkpoint_every: int = pydantic.Field(5_000, ge=0, description="steps between checkpoints, 0 = none")
    compile: Literal["auto", "on", "off"] = pydantic.Field(
        "auto", description=f"torch.compile the gradient step; auto: from {COMPILE_FROM_STEPS:,} steps on"
    )


class _LossGraph(nn.Module):
    """The learner's loss as a module over its trained networks, so `torch.func.functional_call`
    can swap in the parameters that `torch.func.grad` differentiates."""

    def __init__(self, modules: dict[str, nn.Module], loss: Callable[[Tensors], StepOutput]):
        super().__init__()
        self.trained = nn.ModuleDict(modules)
        self.loss = loss

    def forward(self, batch: Tensors) -> StepOutput:
        return self.loss(batch)


class GradientLearner(SavedPolicy):
    """Fit S seeds at once; after fit, `split()` gives one single-seed policy per seed."""

    config_class = GradientConfig

    def __init__(
        self,
        config: GradientConfig | None = None,
        seeds: list[int] | tuple[int, ...] = (0,),
        device: str | torch.device = "cpu",
    ):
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

    def _sample(self) -> tuple[Tensors, Any]:
        """A batch of tensors on the device for `_loss`, and what `_after_step` needs of the draw."""
        raise NotImplementedError

    def _loss(self, batch: Tensors) -> StepOutput:
        """The loss per seed [S], metrics per seed (logged) and feedback tensors for `_after_step`.
        Pure torch on the modules, no host reads: it runs inside the compiled step."""
        raise NotImplementedError

    def _after_descent(self) -> None:
        """Torch updates after each Adam step, inside the compiled step (d3qn: the soft target update)."""

    def _after_step(self, draw: Any, feedback: Tensors) -> None:
        """Host-side updates after each step (d3qn: the replay priorities from the TD errors)."""

    def _training_modules(self) -> dict[str, nn.Module]:
        return self._policy_modules()

    # one gradient step -------------------------------------------------------------------------
    def _eager_step(self, batch: Tensors) -> StepOutput:
        """The gradient by autograd, then `_descend` with torch's fused Adam kernel. The seeds share no
        parameters, so the gradient of the summed losses trains each seed on its own loss."""
        loss, metrics, feedback = self._loss(batch)
        self._descend(torch.autograd.grad(loss.sum(), self.parameters_))
        return loss.detach(), metrics, feedback

    def _functional_step(
        self, batch: Tensors, step_size: torch.Tensor, bias_correction2_sqrt: torch.Tensor
    ) -> StepOutput:
        """The same step with the gradient by torch.func.grad and `_adam_in_graph`: forward, backward
        and update in one traceable graph for torch.compile."""

        def summed_loss(parameters: Tensors):
            loss, metrics, feedback = torch.func.functional_call(self.loss_graph_, parameters, (batch,))
            return loss.sum(), (loss, metrics, feedback)

        parameters = {name: parameter.detach() for name, parameter in self.loss_graph_.named_parameters()}
        gradients, outputs = torch.func.grad(summed_loss, has_aux=True)(parameters)
        with torch.no_grad():
            self._adam_in_graph([gradients[name] for name in parameters], step_size, bias_correction2_sqrt)
            self._after_descent()
        return outputs

    @torch.no_grad()
    def _descend(self, gradients: tuple[torch.Tensor, ...]) -> None:
        """One Adam step by torch's fused kernel, then `_after_descent`. The functional `adam` on the
        optimiser's state: Optimizer.step's per-call bookkeeping costs twice the kernel here."""
        exp_avgs, exp_avg_sqs, steps = self.adam_state_
        adam(
            self.parameter_data_,
            list(gradients),
            exp_avgs,
            exp_avg_sqs,
            [],
            steps,
            foreach=False,
            fused=True,
            capturable=False,
            amsgrad=False,
            beta1=ADAM_BETAS[0],
            beta2=ADAM_BETAS[1],
            lr=self.config.learning_rate,
            weight_decay=0.0,
            eps=ADAM_EPS,
            maximize=False,
        )
        self._after_descent()

    def _adam_in_graph(
        self, gradients: list[torch.Tensor], step_size: torch.Tensor, bias_correction2_sqrt: torch.Tensor
    ) -> None:
        """Torch's Adam update, with this step's bias corrections given as tensors: traced, torch's own
        implementation recomputes them (two pow) in every vector iteration of every parameter, which
        cost more than the update itself (measured: 0.55 ms of 2.3 ms a step for 10 seeds)."""
        exp_avgs, exp_avg_sqs, steps = self.adam_state_
        torch._foreach_add_(steps, 1.0)
        torch._foreach_lerp_(exp_avgs, gradients, 1.0 - ADAM_BETAS[0])
        torch._foreach_mul_(exp_avg_sqs, ADAM_BETAS[1])
        torch._foreach_addcmul_(exp_avg_sqs, gradients, gradients, 1.0 - ADAM_BETAS[1])
        denominators = torch._foreach_add(
            torch._foreach_div(torch._foreach_sqrt(exp_avg_sqs), bias_correction2_sqrt), ADAM_EPS
        )
        steps_taken = torch._foreach_div(torch._foreach_mul(exp_avgs, step_size), denominators)
        torch._foreach_sub_(self.parameter_data_, steps_taken)

    def _adam_scalars(self) -> tuple[torch.Tensor, torch.Tensor]:
        """lr / (1 - beta1^t) and sqrt(1 - beta2^t) of the coming step t, as torch's Adam computes them.
        (t is read back from the device; the step's priorities are read back anyway.)"""
        t = float(self.adam_state_[2][0]) + 1.0
        return (
            torch.tensor(self.config.learning_rate / (1.0 - ADAM_BETAS[0] ** t), device=self.device),
            torch.tensor(math.sqrt(1.0 - ADAM_BETAS[1] ** t), device=self.device),
        )

    def _start_optimiser(self) -> None:
        """Adam with its state created now (as its first step would), so every step is the functional one."""
        self.optimiser_ = torch.optim.Adam(self.parameters_, lr=self.config.learning_rate, fused=True)
        for parameter in self.parameters_:
            self.optimiser_.state[parameter] = {
                "step": torch.zeros((), dtype=torch.float32, device=parameter.device),
                "exp_avg": torch.zeros_like(parameter, memory_format=torch.preserve_format),
                "exp_avg_sq": torch.zeros_like(parameter, memory_format=torch.preserve_format),
            }
        self._refer_to_adam_state()

    def _refer_to_adam_state(self) -> None:
        """The optimiser's state tensors as lists for both Adams (again after load_state_dict replaces them)."""
        state = [self.optimiser_.state[parameter] for parameter in self.parameters_]
        self.adam_state_ = tuple([s[key] for s in state] for key in ("exp_avg", "exp_avg_sq", "step"))

    def _compiles(self) -> bool:
        mode = self.config.compile
        return mode == "on" or (mode == "auto" and self.config.steps >= COMPILE_FROM_STEPS)

    def _compiled_step(self) -> Callable[[Tensors], StepOutput]:
        """`_functional_step` compiled (on its first call), fed this step's Adam scalars."""
        graph = torch.compile(self._functional_step, fullgraph=True, dynamic=False)
        return lambda batch: graph(batch, *self._adam_scalars())

    def _first_step(self, batch: Tensors) -> StepOutput:
        """The first step decides: compiled where it compiles, else eager with one warning."""
        self.step_ = self._eager_step
        if self._compiles():
            compiled = self._compiled_step()
            try:
                outputs = compiled(batch)
            except Exception as error:  # the compiler's failures are many types; the eager step still runs
                reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
                warnings.warn(
                    f"{self.algo}: torch.compile failed ({reason[:200]}); training eagerly",
                    RuntimeWarning,
                    stacklevel=2,
                )
            else:
                self.step_, self.compiled_ = compiled, True
                return outputs
        return self._eager_step(batch)

    def _sampler_state(self) -> dict[str, Any]:
        return {"rngs": [rng.bit_generator.state for rng in self.rngs_]}

    def _load_sampler_state(self, state: dict[str, Any]) -> None:
        for rng, rng_state in zip(self.rngs_, state["rngs"]):
            rng.bit_generator.state = rng_state

    # the loop ----------------------------------------------------------------------------------
    def fit(
        self,
        transitions: Transitions,
        n_actions: int = 25,
        progress: Callable[..., None] | None = None,
        on_checkpoint: Callable[[dict[str, Any]], None] | None = None,
        resume_from: dict[str, Any] | None = None,
    ) -> "GradientLearner":
        """Train for config.steps; `on_checkpoint(state)` every checkpoint_every steps; resume from a state."""
        config = self.config
        self.state_dim_, self.n_actions = transitions.state_dim, n_actions
        self.rngs_ = [np.random.default_rng(seed) for seed in self.seeds]
        self._build(self.state_dim_, n_actions)
        self.loss_graph_ = _LossGraph(self._policy_modules(), self._loss)
        self.parameters_ = list(self.loss_graph_.parameters())
        self.parameter_data_ = [
            parameter.detach() for parameter in self.parameters_
        ]  # the same storage, for Adam
        self._start_optimiser()
        self._start(transitions)
        first_step, self.curve_, self.window_ = 0, [], {}
        if resume_from is not None:
            first_step = self._load_training_state(resume_from)
        self.step_, self.compiled_ = self._first_step, False
        for step in range(first_step, config.steps):
            batch, draw = self._sample()
            loss, metrics, feedback = self.step_(batch)
            self._after_step(draw, feedback)
            for name, value in {"loss": loss, **metrics}.items():
                self.window_[name] = self.window_[name] + value if name in self.window_ else value
            done = step + 1
            if done % config.log_every == 0 or done == config.steps:
                self._log(done, done - (done - 1) // config.log_every * config.log_every)
                if progress is not None:
                    last = self.curve_[-len(self.seeds) :]
                    progress(
                        done,
                        config.steps,
                        **{
                            name: float(np.mean([row[name] for row in last]))
                            for name in last[0]
                            if name not in ("step", "seed")
                        },
                    )
            if (
                on_checkpoint is not None
                and config.checkpoint_every
                and done % config.checkpoint_every == 0
                and done < config.steps
            ):
                on_checkpoint(self.training_state(done))
        if self.compiled_:
            torch.compiler.reset()  # drop the compiled step, whose guards hold this learner and its data
        for module in self._training_modules().values():
            module.eval()
        return self

    def _log(self, step: int, n_steps: int) -> None:
        """One curve row per seed: the metrics averaged over the steps since the last row."""
        means = {name: (total / n_steps).cpu().numpy() for name, total in self.window_.items()}
        self.window_ = {}
        for index, seed in enumerate(self.seeds):
            self.curve_.append(
                {"step": step, "seed": seed, **{name: float(v[index]) for name, v in means.items()}}
            )

    def training_state(self, step: int) -> dict[str, Any]:
        """Everything a resumed fit needs (tensors, numbers and strings only: weights_only loads it),
        copied, so that training on does not change a checkpoint held in memory."""
        return copy.deepcopy(
            {
                "step": step,
                "seeds": self.seeds,
                "curve": list(self.curve_),
                "window": dict(self.window_),
                "modules": {name: module.state_dict() for name, module in self._training_modules().items()},
                "optimiser": self.optimiser_.state_dict(),
                "sampler": self._sampler_state(),
            }
        )

    def _load_training_state(self, state: dict[str, Any]) -> int:
        if list(state["seeds"]) != self.seeds:
            raise ValueError(f"checkpoint is for seeds {state['seeds']}, not {self.seeds}")
        for name, module in self._training_modules().items():
            module.load_state_dict(state["modules"][name])
        self.optimiser_.load_state_dict(state["optimiser"])
        self._refer_to_adam_state()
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
            weights = {name: tensor[index : index + 1].clone() for name, tensor in stacked.items()}
            policy = self.from_weights(
                self.config, seed, self.state_dim_, self.n_actions, weights, self.device
            )
            policy.curve_ = [row for row in self.curve_ if row["seed"] == seed]
            policies.append(policy)
        return policies

    def weights(self) -> dict[str, torch.Tensor]:
        return {
            f"{name}.{key}": tensor
            for name, module in self._policy_modules().items()
            for key, tensor in module.state_dict().items()
        }

    @classmethod
    def from_weights(
        cls,
        config: Any,
        seed: int,
        state_dim: int,
        n_actions: int,
        weights: dict[str, torch.Tensor],
        device: str | torch.device = "cpu",
    ) -> "GradientLearner":
        policy = cls(config, seeds=[seed], device=device)
        policy.state_dim_, policy.n_actions = state_dim, n_actions
        policy._build(state_dim, n_actions)
        for name, module in policy._policy_modules().items():
            prefix = f"{name}."
            module.load_state_dict(
                {key[len(prefix) :]: value for key, value in weights.items() if key.startswith(prefix)}
            )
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
        outputs = [
            module(torch.tensor(states[start : start + PREDICT_CHUNK], device=self.device)[None])[0]
            for start in range(0, len(states), PREDICT_CHUNK)
        ]
        if not outputs:
            return np.zeros((0, self.n_actions))
        return torch.cat(outputs).double().cpu().numpy()
