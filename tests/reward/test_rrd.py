import numpy as np
import pytest
import torch

from sepsis_rl.reward.batch import TrajectoryBatch
from sepsis_rl.reward.config import RRDConfig
from sepsis_rl.reward.rrd import RRDRewardModel, rrd_loss


def test_rrd_loss_and_its_unbiased_correction_on_a_hand_case():
    # one trajectory of T = 4 steps, K = 2 sampled rewards 1 and 3: mean 2, s^2 = 2
    rewards, mask, lengths = torch.tensor([[1.0, 3.0]]), torch.tensor([[True, True]]), torch.tensor([4])
    # R_ep = 12: (12/4 - 2)^2 = 1; correction s^2 (1 - K/T) / K = 2 * 0.5 / 2 = 0.5
    assert rrd_loss(rewards, mask, lengths, torch.tensor([12.0]), unbiased=False).item() == pytest.approx(1.0)
    assert rrd_loss(rewards, mask, lengths, torch.tensor([12.0]), unbiased=True).item() == pytest.approx(0.5)


def test_unbiased_equals_biased_when_every_step_is_sampled_and_masked_rewards_are_ignored():
    rewards, mask = torch.tensor([[1.0, 3.0, 99.0]]), torch.tensor([[True, True, False]])
    lengths, returns = torch.tensor([2]), torch.tensor([2.0])
    biased = rrd_loss(rewards, mask, lengths, returns, unbiased=False).item()
    assert biased == pytest.approx((1 - 2) ** 2)
    assert rrd_loss(rewards, mask, lengths, returns, unbiased=True).item() == pytest.approx(biased)


@pytest.mark.parametrize("unbiased", [False, True])
def test_rrd_recovers_a_dense_reward_from_returns_only(unbiased):
    rng = np.random.default_rng(0)
    lengths = rng.integers(3, 11, 400)
    mask = np.arange(10)[None, :] < lengths[:, None]
    states = (rng.normal(size=(400, 10, 3)) * mask[..., None]).astype(np.float32)
    actions = rng.integers(0, 5, (400, 10)) * mask
    true_rewards = (actions == 0) * mask * 1.0
    batch = TrajectoryBatch(states, actions, lengths)
    config = RRDConfig(steps=600, eval_every=200, n_samples=4, hidden_dim=32)
    model = RRDRewardModel(config, 5, unbiased=unbiased).fit(
        batch, true_rewards.sum(axis=1), val=(batch, true_rewards.sum(axis=1))
    )
    predicted = model.predict(batch)
    assert np.corrcoef(predicted[mask], true_rewards[mask])[0, 1] > 0.9
    assert (predicted[~mask] == 0).all()
    loaded = RRDRewardModel.from_state_dict(model.state_dict())
    np.testing.assert_allclose(loaded.predict(batch), predicted, atol=1e-6)


def test_partial_fit_reads_only_the_drawn_trajectories():
    rng = np.random.default_rng(1)
    lengths = rng.integers(3, 11, 50)
    mask = np.arange(10)[None, :] < lengths[:, None]
    batch = TrajectoryBatch(
        (rng.normal(size=(50, 10, 3)) * mask[..., None]).astype(np.float32),
        rng.integers(0, 5, (50, 10)) * mask,
        lengths,
    )
    asked = []

    class Source:
        lengths = batch.lengths

        def subset(self, indices):
            asked.append(len(indices))
            return batch.subset(indices)

    config = RRDConfig(steps=1, batch_size=4, n_samples=4, hidden_dim=8)
    model = RRDRewardModel(config, 5).partial_fit(Source(), rng.normal(size=50), 2)
    assert asked[0] == 1 and 1 <= asked[1] <= 8  # the network's shape, then 2 steps x 4 draws
    assert np.isfinite(model.predict(batch)).all() and model.predict(batch)[~mask].sum() == 0
