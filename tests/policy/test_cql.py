import torch

from sepsis_rl.policy.d3qn import conservative_penalty


def test_conservative_term_by_hand():
    q = torch.tensor([[[0.0, 0.0], [1.0, 3.0]]])
    q_taken = torch.tensor([[0.0, 3.0]])
    expected = (
        (torch.log(torch.tensor(2.0)) - 0.0) + (torch.logsumexp(torch.tensor([1.0, 3.0]), 0) - 3.0)
    ) / 2
    torch.testing.assert_close(conservative_penalty(q, q_taken), expected.reshape(1))
