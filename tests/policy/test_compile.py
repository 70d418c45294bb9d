"""The compiled gradient step (torch.compile of forward, backward and Adam) against the eager one."""

import copy
import re

import pytest
import torch

from sepsis_rl.policy import BCQ, CQL, D3QN, D3QNEC, BehaviourCloning, trainer
from sepsis_rl.policy.trainer import COMPILE_FROM_STEPS


def built(cls, transitions, n_actions):
    """A learner after one eager step, in training mode, with its state to come back to."""
    learner = cls(cls.config_class(steps=1, compile="off"), seeds=[0, 1]).fit(transitions, n_actions)
    for module in learner._training_modules().values():
        module.train()
    return learner, learner.training_state(1)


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
    """torch.func.grad + `_adam_in_graph`, traced as it runs (uncompiled) and compiled, against autograd +
    torch's fused Adam, from the same state on the same batch."""
    learner, state = built(cls, cohort_transitions, 25)
    batch, _ = learner._sample()
    eager_loss, eager_metrics, eager_feedback = learner._eager_step(batch)
    eager = copy.deepcopy(learner.training_state(2)["modules"])
    eager_adam = copy.deepcopy(learner.optimiser_.state_dict()["state"])
    learner._load_training_state(state)
    step = (
        learner._compiled_step()
        if compiled
        else lambda batch: learner._functional_step(batch, *learner._adam_scalars())
    )
    loss, metrics, feedback = step(batch)
    functional = learner.training_state(2)["modules"]
    names = [name for name, _ in learner.loss_graph_.named_parameters()]
    for index, values in learner.optimiser_.state_dict()["state"].items():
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
    short = D3QN(D3QN.config_class(steps=30), seeds=[0])
    assert not short._compiles()
    assert D3QN(D3QN.config_class(steps=COMPILE_FROM_STEPS), seeds=[0])._compiles()
    assert D3QN(D3QN.config_class(steps=30, compile="on"), seeds=[0])._compiles()
    assert not D3QN(D3QN.config_class(steps=10 * COMPILE_FROM_STEPS, compile="off"), seeds=[0])._compiles()
    assert not short.fit(chain_transitions, 4).compiled_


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


def test_the_adam_scalars_are_the_bias_corrections_of_the_coming_step(chain_transitions):
    learner = D3QN(D3QN.config_class(steps=2, learning_rate=0.01, compile="off"), seeds=[0]).fit(
        chain_transitions, 4
    )
    step_size, bias_correction2_sqrt = learner._adam_scalars()  # two steps taken: t = 3
    assert float(step_size) == pytest.approx(0.01 / (1 - 0.9**3))  # 0.01 / 0.271
    assert float(bias_correction2_sqrt) == pytest.approx((1 - 0.999**3) ** 0.5)  # sqrt(0.002997)
