"""SAC: the tanh-Gaussian log-probability, the Polyak step, and learning a one-step bandit."""

import numpy as np
import pytest
import torch

from sepsis_rl.maze.config import SACConfig
from sepsis_rl.maze.sac import SAC, Actor


def test_tanh_gaussian_log_prob_matches_the_change_of_variables():
    torch.manual_seed(0)
    actor = Actor(obs_dim=3, action_dim=2, hidden=8)
    obs = torch.randn(64, 3)
    torch.manual_seed(1)
    action, log_prob = actor(obs)
    mean, log_std = actor.body(obs).chunk(2, dim=-1)
    base = torch.distributions.Normal(mean, log_std.clamp(-5, 2).exp())
    squashed = torch.distributions.TransformedDistribution(base, torch.distributions.TanhTransform())
    expected = squashed.log_prob(action.clamp(-1 + 1e-6, 1 - 1e-6)).sum(-1)
    keep = action.abs().max(dim=-1).values < 0.999  # away from the edge where clamping changes atanh
    torch.testing.assert_close(log_prob[keep], expected[keep], atol=1e-3, rtol=1e-4)
    assert (action.abs() < 1).all()


def test_target_critic_moves_by_tau():
    config = SACConfig(tau=0.25, batch_size=8)
    agent = SAC(config, obs_dim=2, action_dim=1)
    before = [parameter.clone() for parameter in agent.critic_target.parameters()]
    rng = np.random.default_rng(0)
    batch = [
        rng.normal(size=(8, 2)),
        rng.uniform(-1, 1, (8, 1)),
        rng.normal(size=8),
        rng.normal(size=(8, 2)),
        np.zeros(8),
    ]
    agent.update(*batch)
    for old, new, online in zip(before, agent.critic_target.parameters(), agent.critic.parameters()):
        torch.testing.assert_close(new, 0.75 * old + 0.25 * online)


def test_learns_the_best_action_of_a_one_step_bandit():
    """r = -(a - 0.5)^2 then the episode ends: the deterministic action must move to about 0.5."""
    torch.manual_seed(0)
    agent = SAC(SACConfig(temperature=0.01, batch_size=64), obs_dim=1, action_dim=1)
    rng = np.random.default_rng(0)
    obs = np.zeros((64, 1), dtype=np.float32)
    for _ in range(400):
        actions = rng.uniform(-1, 1, (64, 1)).astype(np.float32)
        rewards = -((actions[:, 0] - 0.5) ** 2)
        agent.update(obs, actions, rewards, obs, np.ones(64))
    assert agent.act(np.zeros(1), deterministic=True)[0] == pytest.approx(0.5, abs=0.15)
