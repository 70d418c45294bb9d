import numpy as np

from sepsis_rl.data.views import Transitions
from sepsis_rl.policy.bc import BCConfig, BehaviourCloning
from sepsis_rl.policy.registry import load_policy


def test_behaviour_cloning_recovers_the_physicians_probabilities(tmp_path):
    """In state +1 physicians give action 1 with p 0.75 (else 0); in state -1 always action 2."""
    rng = np.random.default_rng(0)
    signs = rng.choice([-1.0, 1.0], 4000)
    actions = np.where(signs > 0, np.where(rng.random(4000) < 0.75, 1, 0), 2)
    states = signs[:, None].astype(np.float32)
    transitions = Transitions(
        states, actions, np.zeros(4000, np.float32), states, np.ones(4000, np.float32), np.arange(4000)
    )
    policy = BehaviourCloning(BCConfig(steps=300, learning_rate=3e-3, batch_size=64, log_every=100)).fit(
        transitions, n_actions=3
    )
    probabilities = policy.action_probabilities(np.array([[1.0], [-1.0]], dtype=np.float32))
    np.testing.assert_allclose(probabilities[0], [0.25, 0.75, 0.0], atol=0.06)
    assert probabilities[1, 2] > 0.95
    assert policy.q_values(states) is None
    loaded = load_policy(policy.save(tmp_path / "bc"))
    np.testing.assert_allclose(
        loaded.action_probabilities(states[:5]), policy.action_probabilities(states[:5])
    )
