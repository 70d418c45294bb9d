import numpy as np
import pandas as pd
import torch

from sepsis_rl.data.table import validate_trajectories
from sepsis_rl.data.views import transitions_from_table
from sepsis_rl.policy.d3qn import D3QN, D3QNConfig
from sepsis_rl.policy.d3qn_ec import D3QNEC, D3QNECConfig, episodic_memory_values

FAST = dict(steps=80, learning_rate=1e-3, tau=0.01, log_every=20)


def memory_table():
    """Three one-step stays with action 1 (two at nearby states) and one with action 0."""
    return pd.DataFrame(
        {
            "icustayid": [0, 1, 2, 3],
            "step": [0, 0, 0, 0],
            "s_a": [0.0, 0.1, 5.0, 0.0],
            "action": [1, 1, 1, 0],
            "done": [True] * 4,
            "reward_terminal": [-15.0, 15.0, -15.0, 3.0],
        }
    )


def test_memory_is_the_best_return_among_the_k_nearest_keys_of_the_same_action():
    transitions = transitions_from_table(
        validate_trajectories(memory_table(), "table", ["reward_terminal"]), "terminal"
    )
    nearest_two = episodic_memory_values(
        transitions, 0.99, key_dim=4, n_neighbors=2, projection_seed=0, n_actions=2
    )
    assert nearest_two.tolist() == [15.0, 15.0, 15.0, 3.0]  # stay 2's nearest other key is stay 1's
    itself = episodic_memory_values(
        transitions, 0.99, key_dim=4, n_neighbors=1, projection_seed=0, n_actions=2
    )
    assert itself.tolist() == [-15.0, 15.0, -15.0, 3.0]  # k = 1: each its own return; action 0 apart


def test_memory_uses_discounted_monte_carlo_returns(chain_transitions):
    memory = episodic_memory_values(
        chain_transitions, 0.9, key_dim=2, n_neighbors=1, projection_seed=0, n_actions=4
    )
    first_steps = chain_transitions.dones == 0
    expected = np.where(chain_transitions.rewards[1:][first_steps[:-1]] > 0, 0.9 * 15, -0.9 * 15)
    assert set(np.round(memory[first_steps], 4)) <= {13.5, -13.5}
    # with k = 1 a first step can find an identical key of another stay: never better than the best of them
    assert (memory[first_steps] >= expected).all()


def test_mu_zero_is_d3qn_exactly(chain_transitions):
    d3qn = D3QN(D3QNConfig(**FAST), seeds=[0, 1]).fit(chain_transitions, 4)
    ec = D3QNEC(D3QNECConfig(mu=0.0, **FAST), seeds=[0, 1]).fit(chain_transitions, 4)
    for name, tensor in d3qn.weights().items():
        assert torch.equal(tensor, ec.weights()[name]), name
    assert d3qn.curve_ == ec.curve_


def test_the_memory_term_changes_the_update(chain_transitions):
    d3qn = D3QN(D3QNConfig(**FAST), seeds=[0]).fit(chain_transitions, 4)
    ec = D3QNEC(D3QNECConfig(mu=0.3, **FAST), seeds=[0]).fit(chain_transitions, 4)
    assert not torch.equal(
        d3qn.weights()["online.streams.head.weight"], ec.weights()["online.streams.head.weight"]
    )
