"""The gradient of a learner's loss over its stacked seeds: by autograd, or as one compiled graph.

The seeds share no parameters, so the gradient of the summed per-seed losses trains each seed on
its own loss. `eager_gradients` is autograd's. `compiled_gradients` is `torch.func.grad` of the same
loss under torch.compile, forward and backward in one graph: these networks are small, and an eager
step is mostly the fixed cost of ~150 separate kernels (reports/benchmarks/trainer.md). The Adam step
that follows is torch's fused kernel either way (trainer.py), so the two paths differ only in the
gradient's float rounding, not bit for bit; each is deterministic.

The compile is a fixed cost (smaller once inductor has cached the kernels on disk) that a short run
does not earn back, so `compile="auto"` compiles from COMPILE_FROM_STEPS steps on.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import nn

Tensors = dict[str, torch.Tensor]
StepOutput = tuple[torch.Tensor, Tensors, Tensors]  # loss [S], metrics {name: [S]}, feedback for _after_step
# batch -> the gradient of every parameter of the loss module (in its parameters() order), and the step's output
Gradients = Callable[[Tensors], tuple[list[torch.Tensor], StepOutput]]
COMPILE_FROM_STEPS = 10_000  # compile="auto": below this the compile costs more than it saves


def compiles(mode: str, steps: int) -> bool:
    """Whether a fit of `steps` steps with config `compile=mode` ("auto", "on", "off") compiles."""
    return mode == "on" or (mode == "auto" and steps >= COMPILE_FROM_STEPS)


class LossModule(nn.Module):
    """A learner's loss as a module over its trained networks, so that `torch.func.functional_call`
    can swap in the parameters that `torch.func.grad` differentiates."""

    def __init__(self, modules: dict[str, nn.Module], loss: Callable[[Tensors], StepOutput]):
        super().__init__()
        self.trained = nn.ModuleDict(modules)
        self.loss = loss

    def forward(self, batch: Tensors) -> StepOutput:
        return self.loss(batch)


def eager_gradients(loss_module: LossModule) -> Gradients:
    parameters = list(loss_module.parameters())

    def gradients(batch: Tensors) -> tuple[list[torch.Tensor], StepOutput]:
        loss, metrics, feedback = loss_module(batch)
        return list(torch.autograd.grad(loss.sum(), parameters)), (loss.detach(), metrics, feedback)

    return gradients


def functional_gradients(loss_module: LossModule) -> Gradients:
    """The same gradients by `torch.func.grad`, which torch.compile traces into one graph."""

    def summed_loss(parameters: Tensors, batch: Tensors) -> tuple[torch.Tensor, StepOutput]:
        loss, metrics, feedback = torch.func.functional_call(loss_module, parameters, (batch,))
        return loss.sum(), (loss, metrics, feedback)

    def gradients(batch: Tensors) -> tuple[list[torch.Tensor], StepOutput]:
        parameters = {name: parameter.detach() for name, parameter in loss_module.named_parameters()}
        by_name, outputs = torch.func.grad(summed_loss, has_aux=True)(parameters, batch)
        return list(by_name.values()), outputs

    return gradients


def compiled_gradients(loss_module: LossModule) -> Gradients:
    """`functional_gradients` compiled on its first call (which raises if the compiler cannot run)."""
    return torch.compile(functional_gradients(loss_module), fullgraph=True, dynamic=False)
