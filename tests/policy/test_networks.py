import torch
from torch import nn

from sepsis_rl.policy.networks import (
    DuelingQNetwork,
    StackedBatchNorm,
    StackedLinear,
    dueling_q,
    seed_generators,
)


def test_dueling_aggregation_by_hand():
    value = torch.tensor([[[2.0]]])
    advantage = torch.tensor([[[1.0, 3.0, -1.0]]])  # mean 1
    assert dueling_q(value, advantage).tolist() == [[[2.0, 4.0, 0.0]]]


def test_stacked_batch_norm_is_batch_norm_per_seed():
    torch.manual_seed(0)
    inputs = torch.randn(3, 16, 5)
    stacked = StackedBatchNorm(3, 5)
    with torch.no_grad():
        stacked.weight.uniform_()
        stacked.bias.uniform_()
    outputs = stacked(inputs)
    for seed in range(3):
        reference = nn.BatchNorm1d(5)
        with torch.no_grad():
            reference.weight.copy_(stacked.weight[seed])
            reference.bias.copy_(stacked.bias[seed])
        torch.testing.assert_close(outputs[seed], reference(inputs[seed]))
        torch.testing.assert_close(stacked.running_var[seed], reference.running_var)
    stacked.eval()
    torch.testing.assert_close(
        stacked(inputs)[0],
        ((inputs[0] - stacked.running_mean[0]) / torch.sqrt(stacked.running_var[0] + 1e-5))
        * stacked.weight[0]
        + stacked.bias[0],
    )


def test_a_seed_starts_the_same_whichever_seeds_share_its_stack():
    alone = StackedLinear(seed_generators([3]), 4, 2)
    shared = StackedLinear(seed_generators([1, 3]), 4, 2)
    assert torch.equal(alone.weight[0], shared.weight[1])
    assert not torch.equal(shared.weight[0], shared.weight[1])


def test_dueling_network_shapes_and_seeds_are_independent():
    network = DuelingQNetwork(seed_generators([0, 1]), state_dim=6, n_actions=25)
    states = torch.randn(2, 8, 6)
    q = network(states)
    assert q.shape == (2, 8, 25)
    changed = states.clone()
    changed[1] += 1.0
    assert torch.equal(network(changed)[0], q[0])  # seed 0 does not see seed 1's inputs


def test_dueling_network_applies_the_aggregation_to_its_streams():
    network = DuelingQNetwork(seed_generators([0]), state_dim=3, n_actions=4)
    states = torch.randn(1, 10, 3)
    streams = network.streams(states)
    torch.testing.assert_close(network(states), dueling_q(streams[..., :1], streams[..., 1:]))
