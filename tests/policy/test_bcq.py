import numpy as np
import torch

from sepsis_rl.data.table import validate_trajectories
from sepsis_rl.data.views import transitions_from_table
from sepsis_rl.policy.bcq import BCQ, BCQConfig
from sepsis_rl.policy.d3qn import D3QN, D3QNConfig
from sepsis_rl.policy.support import allowed_from_logits

from .conftest import cohort_table


def test_allowed_actions_by_hand():
    probabilities = torch.tensor([[0.5, 0.2, 0.14, 0.16]])  # ratios to the max: 1, 0.4, 0.28, 0.32
    assert allowed_from_logits(probabilities.log(), 0.3).tolist() == [[True, True, False, True]]
    assert allowed_from_logits(probabilities.log(), 0.0).all()


def test_greedy_actions_stay_among_the_physicians_plausible_ones():
    """Physicians here only ever give actions 6 and 18: BCQ never recommends anything else."""
    table = cohort_table(n_stays=150)
    table["action"] = np.where(table["s_0"] > 0, 6, 18)
    transitions = transitions_from_table(
        validate_trajectories(table, "table", ["reward_terminal"]), "terminal"
    )
    policy = BCQ(BCQConfig(steps=300, learning_rate=1e-3, log_every=100), seeds=[0]).fit(transitions)
    probe = np.random.default_rng(1).normal(size=(200, 4)).astype(np.float32)
    assert set(policy.greedy_action(probe).tolist()) <= {6, 18}
    probabilities = policy.action_probabilities(probe)
    assert probabilities[:, [a for a in range(25) if a not in (6, 18)]].max() < 1e-6
    assert torch.isfinite(torch.from_numpy(policy.q_values(probe))).all()


def test_bcq_draws_uniform_mini_batches_where_d3qn_draws_by_priority(cohort_transitions):
    """bcq is not d3qn under another name: on the same data and seed, d3qn's replay moves its mass
    to the large TD errors while bcq's stays uniform, and the two learn different Q-values."""
    settings = dict(steps=60, learning_rate=1e-3, log_every=60, compile="off")
    bcq = BCQ(BCQConfig(**settings), seeds=[0]).fit(cohort_transitions)
    d3qn = D3QN(D3QNConfig(**settings), seeds=[0]).fit(cohort_transitions)
    uniform = np.full((1, len(cohort_transitions)), 1 / len(cohort_transitions))
    assert np.allclose(bcq.replay_.probabilities(), uniform)
    assert not np.allclose(d3qn.replay_.probabilities(), uniform, rtol=0.1)
    probe = cohort_transitions.states[:100]
    assert np.abs(bcq.q_values(probe) - d3qn.q_values(probe)).max() > 1e-3
