"""The policy benchmark's like-for-like learner is double DQN as d3rlpy has it: no dueling head, no
batch norm, ReLU, uniform replay, hard target copies; and (in .venv-interop, where d3rlpy is
installed) d3rlpy's DoubleDQN it is timed against has the same network and settings."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from sepsis_rl.policy.d3qn import D3QN, D3QNConfig
from sepsis_rl.policy.networks import DuelingQNetwork, StackedBatchNorm, StackedLinear, StackedMLP
from sepsis_rl.policy.replay import UniformReplay
from sepsis_rl.policy.trainer import Trainer
from tests.benchmarks.benchmark_scripts import load_script

benchmark = load_script("policy.py", "policy_benchmark")
synthetic_transitions = load_script("synthetic_data.py", "synthetic_data").synthetic_transitions

TRANSITIONS = synthetic_transitions(500, benchmark.STATE_DIM, benchmark.STAY_LENGTH)


def like_d3rlpy_trainer(**changes) -> tuple[D3QN, Trainer]:
    learner = D3QN(D3QNConfig(**{**benchmark.LIKE_D3RLPY, **changes}, compile="off"), seeds=[0])
    return learner, Trainer(learner, TRANSITIONS, benchmark.N_ACTIONS)


def linear_shapes_of_ours(learner: D3QN) -> list[tuple[int, int]]:
    return [tuple(m.weight.shape[1:]) for m in learner.online.modules() if isinstance(m, StackedLinear)]


def test_the_like_for_like_learner_has_no_dueling_head_batch_norm_or_prioritised_replay():
    learner, _ = like_d3rlpy_trainer()
    modules = list(learner.online.modules())
    assert isinstance(learner.online, StackedMLP) and learner.imitation is None
    assert not any(isinstance(module, (DuelingQNetwork, StackedBatchNorm)) for module in modules)
    assert learner.online.activation is torch.nn.functional.relu
    assert linear_shapes_of_ours(learner) == [(48, 128), (128, 128), (128, 25)]
    assert isinstance(learner.replay_, UniformReplay)
    batch, _ = learner._sample()
    assert set(batch) == {"index"}  # no importance weights


def test_the_like_for_like_target_is_copied_every_n_steps_and_left_alone_between():
    learner, trainer = like_d3rlpy_trainer(target_update_every=3, learning_rate=1e-2)
    initial = [parameter.clone() for parameter in learner.target.parameters()]
    for step in range(1, 7):
        trainer.step(learner._sample()[0])
        target, online = list(learner.target.parameters()), list(learner.online.parameters())
        if step % 3 == 0:
            assert all(torch.equal(t, o) for t, o in zip(target, online)), step
            initial = [parameter.clone() for parameter in target]
        else:
            assert all(torch.equal(t, i) for t, i in zip(target, initial)), step
            assert not all(torch.equal(t, o) for t, o in zip(target, online)), step


@pytest.mark.interop
def test_d3rlpy_double_dqn_has_our_network_and_settings():
    """Needs the interop extra (d3rlpy 2.x), so `make test-interop` runs it in .venv-interop; skipped
    where d3rlpy is not installed."""
    d3rlpy = pytest.importorskip("d3rlpy")
    algo = benchmark.d3rlpy_double_dqn(d3rlpy)
    algo.build_with_dataset(benchmark.d3rlpy_dataset(d3rlpy, TRANSITIONS))
    q_function = algo.impl.q_function
    learner, _ = like_d3rlpy_trainer()
    theirs = [(m.in_features, m.out_features) for m in q_function.modules() if isinstance(m, nn.Linear)]
    assert theirs == linear_shapes_of_ours(learner)
    assert sum(p.numel() for p in q_function.parameters()) == sum(
        p.numel() for p in learner.online.parameters()
    )
    assert any(isinstance(m, nn.ReLU) for m in q_function.modules())
    assert not any(isinstance(m, (nn.BatchNorm1d, nn.LayerNorm, nn.Dropout)) for m in q_function.modules())
    config, defaults = algo.config, d3rlpy.algos.DoubleDQNConfig()
    assert (
        config.target_update_interval == defaults.target_update_interval == learner.config.target_update_every
    )
    assert (config.batch_size, config.learning_rate, config.gamma) == (
        learner.config.batch_size,
        learner.config.learning_rate,
        learner.config.gamma,
    )
    assert isinstance(algo.impl.q_function_optim, torch.optim.Adam)
