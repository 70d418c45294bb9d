import torch

from sepsis_rl.policy import CQL
from sepsis_rl.policy.cql import CQLConfig


def test_conservative_term_by_hand():
    cql = CQL(CQLConfig(cql_alpha=0.5))
    q = torch.tensor([[[0.0, 0.0], [1.0, 3.0]]])
    q_taken = torch.tensor([[0.0, 3.0]])
    expected = 0.5 * ((torch.log(torch.tensor(2.0)) - 0.0) + (torch.logsumexp(torch.tensor([1.0, 3.0]), 0) - 3.0)) / 2
    torch.testing.assert_close(cql._extra_loss(q, q_taken, None, None, None), expected.reshape(1))
