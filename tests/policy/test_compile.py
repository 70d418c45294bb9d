"""The compiled gradient (torch.compile of forward and backward) against the eager one, in the step."""

import copy
import re
from pathlib import Path

import pytest
import torch

from sepsis_rl.policy import trainer
from sepsis_rl.policy.bc import BehaviourCloning
from sepsis_rl.policy.bcq import BCQ
from sepsis_rl.policy.compiled_step import (
    COMPILE_FROM_STEPS,
    compiled_gradients,
    compiles,
    functional_gradients,
)
from sepsis_rl.policy.cql import CQL
from sepsis_rl.policy.d3qn import D3QN
from sepsis_rl.policy.d3qn_ec import D3QNEC
from sepsis_rl.policy.trainer import Trainer


def built(cls, transitions, n_actions):
    """A trainer after one eager step, in training mode, with its state to come back to."""
    trainer = Trainer(cls(cls.config_class(steps=1, compile="off"), seeds=[0, 1]), transitions, n_actions)
    trainer.run()
    for module in trainer.learner._training_modules().values():
        module.train()
    return trainer, trainer.state(1)


ALGORITHMS = [D3QNEC, CQL, BCQ, BehaviourCloning]


def before_batch_norm(name: str) -> bool:
    """A bias before batch norm has zero gradient in exact arithmetic (the norm removes the mean):
    its gradient is rounding noise, which Adam scales to a step of +-lr either way."""
    return re.search(r"(^|\.)linears\.\d+\.bias$", name) is not None


@pytest.mark.parametrize(
    "cls, compiled",
    [
        *[(cls, False) for cls in ALGORITHMS],
        (D3QNEC, True),
        *[pytest.param(cls, True, marks=pytest.mark.slow) for cls in ALGORITHMS[1:]],
    ],
)
def test_the_functional_step_is_the_eager_step(cls, compiled, cohort_transitions):
    """The step with torch.func.grad's gradient, run as it is (uncompiled) and compiled, against the step
    with autograd's, from the same state on the same batch."""
    trainer, state = built(cls, cohort_transitions, 25)
    batch, _ = trainer.learner._sample()
    eager_loss, eager_metrics, eager_feedback = trainer.step(batch)
    eager = copy.deepcopy(trainer.state(2)["modules"])
    eager_adam = copy.deepcopy(trainer.optimiser.state_dict()["state"])
    trainer.load_state(state)
    trainer.gradients = (compiled_gradients if compiled else functional_gradients)(trainer.loss_module)
    loss, metrics, feedback = trainer.step(batch)
    functional = trainer.state(2)["modules"]
    names = [name for name, _ in trainer.loss_module.named_parameters()]
    for index, values in trainer.optimiser.state_dict()["state"].items():
        assert values["step"] == eager_adam[index]["step"] == 2
        for moment in ("exp_avg", "exp_avg_sq") if not before_batch_norm(names[index]) else ():
            expected = eager_adam[index][moment]
            torch.testing.assert_close(
                values[moment],
                expected,
                rtol=1e-3,
                atol=1e-4 * float(expected.abs().max()),
                msg=lambda text: f"{names[index]} {moment}: {text}",
            )

    torch.testing.assert_close(loss, eager_loss, rtol=1e-5, atol=1e-5)
    for name in metrics:
        torch.testing.assert_close(metrics[name], eager_metrics[name], rtol=1e-5, atol=1e-5)
    for name in feedback:
        torch.testing.assert_close(feedback[name], eager_feedback[name], rtol=1e-5, atol=1e-5)
    for module, tensors in eager.items():
        for name, tensor in tensors.items():
            if before_batch_norm(name):
                continue
            before = state["modules"][module][name]  # the step's change (~lr; the target's ~tau lr), to 0.1%
            change = tensor - before  # or to the few ulps of the weight it is measured on
            tolerance = 1e-3 * float(change.abs().max()) + 4 * torch.finfo(torch.float32).eps * float(
                before.abs().max()
            )
            torch.testing.assert_close(
                functional[module][name] - before,
                change,
                rtol=1e-3,
                atol=tolerance,
                msg=lambda text: f"{module}.{name}: {text}",
            )


def test_compile_auto_compiles_long_runs_only(chain_transitions):
    assert not compiles("auto", 30)
    assert compiles("auto", COMPILE_FROM_STEPS)
    assert compiles("on", 30)
    assert not compiles("off", 10 * COMPILE_FROM_STEPS)
    assert not D3QN(D3QN.config_class(steps=30), seeds=[0]).fit(chain_transitions, 4).compiled_


def test_a_compiler_failure_trains_eagerly_with_one_warning(chain_transitions, monkeypatch):
    def no_compiler(function, **options):
        def fails(*args):
            raise RuntimeError("InductorError: no working C++ compiler found\nmore detail")

        return fails

    monkeypatch.setattr(trainer.torch, "compile", no_compiler)
    with pytest.warns(
        RuntimeWarning,
        match=r"d3qn: torch.compile failed \(InductorError: no working C\+\+ "
        r"compiler found\); training eagerly",
    ):
        fallen_back = D3QN(D3QN.config_class(steps=40, compile="on"), seeds=[0]).fit(chain_transitions, 4)
    eager = D3QN(D3QN.config_class(steps=40, compile="off"), seeds=[0]).fit(chain_transitions, 4)
    assert not fallen_back.compiled_
    for name, tensor in eager.weights().items():
        assert torch.equal(tensor, fallen_back.weights()[name]), name


@pytest.mark.slow
def test_compiled_training_is_repeatable_and_resumes_exactly(chain_transitions):
    config = D3QNEC.config_class(steps=120, log_every=20, checkpoint_every=60, compile="on")
    checkpoints = []
    first = D3QNEC(config, seeds=[0, 1]).fit(chain_transitions, 4, on_checkpoint=checkpoints.append)
    again = D3QNEC(config, seeds=[0, 1]).fit(chain_transitions, 4)
    resumed = D3QNEC(config, seeds=[0, 1]).fit(chain_transitions, 4, resume_from=checkpoints[0])
    assert first.compiled_ and again.compiled_ and resumed.compiled_
    for name, tensor in first.weights().items():
        assert torch.equal(tensor, again.weights()[name]), name
        assert torch.equal(tensor, resumed.weights()[name]), name
    assert first.curve_ == again.curve_ == resumed.curve_


def test_the_first_adam_step_moves_each_weight_by_the_step_size(chain_transitions):
    """Bias-corrected, Adam's first step is lr * g / (|g| + eps): lr for every weight whose gradient is
    far above eps (uncorrected, it would be lr * 0.1 / sqrt(0.001), 3.2 lr)."""
    untrained = D3QN(D3QN.config_class(steps=1, learning_rate=0.01, compile="off"), seeds=[0])
    trainer = Trainer(untrained, chain_transitions, 4)
    before = copy.deepcopy(untrained.online.state_dict())
    trainer.run()
    for name, weight in untrained.online.named_parameters():
        change = (weight.detach() - before[name]).abs()
        assert float(change.max()) <= 0.01 * (1 + 1e-5), name
        if not before_batch_norm(name):
            assert float(change.median()) == pytest.approx(0.01, rel=1e-3), name


def test_the_learners_use_public_torch_api_only():
    """Private torch functions (torch._foreach_*, torch.optim.adam.adam) change without notice between
    releases; the learners keep to torch's public API."""
    package = Path(trainer.__file__).parent
    private = re.compile(r"torch\._[a-z]|torch\.optim\.[a-z_]+\.[a-z_]+\(|from torch\.optim\.[a-z_]+ import")
    for source in sorted(package.glob("*.py")):
        for number, line in enumerate(source.read_text().splitlines(), 1):
            assert not private.search(line), f"{source.name}:{number}: {line.strip()}"
