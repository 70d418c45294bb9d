import numpy as np

from sepsis_rl.policy.replay import PrioritisedReplay


def replay_with_priorities(td_errors, seeds=(0,)):
    replay = PrioritisedReplay(len(td_errors), [np.random.default_rng(seed) for seed in seeds])
    indices = np.tile(np.arange(len(td_errors)), (len(seeds), 1))
    replay.update(indices, np.tile(td_errors, (len(seeds), 1)))
    return replay


def test_priorities_and_probabilities_by_hand():
    replay = replay_with_priorities(np.array([0.0, 1.0, -3.0]))
    priorities = (np.array([0.0, 1.0, 3.0]) + 0.01) ** 0.6
    np.testing.assert_allclose(replay.probabilities()[0], priorities / priorities.sum())
    np.testing.assert_allclose(replay.total()[0, 0], priorities.sum())


def test_descent_maps_cumulative_mass_to_the_right_transition():
    """Exact, not statistical: a fine grid of masses lands in each interval in proportion to P(i)."""
    rng = np.random.default_rng(3)
    replay = replay_with_priorities(rng.normal(size=1000) * rng.exponential(size=1000))
    probabilities = replay.probabilities()[0]
    grid = (np.arange(100_000) + 0.5) / 100_000
    indices = replay.index_of_mass(grid[None] * replay.total())[0]
    expected = np.minimum(np.searchsorted(np.cumsum(probabilities), grid, side="right"), 999)
    assert np.array_equal(indices, expected)


def test_sampling_matches_probabilities_chi_square():
    """Seeded, so it cannot flake: 64,000 stratified draws over 8 transitions, chi-square below
    the 0.999 quantile of chi2(7) (24.3); sampling uniformly instead gives a statistic in the hundreds."""
    replay = replay_with_priorities(np.array([0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 0.1, 3.0]))
    counts = np.zeros(8)
    for _ in range(2000):
        indices, _ = replay.sample(32)
        counts += np.bincount(indices[0], minlength=8)
    expected = replay.probabilities()[0] * counts.sum()
    assert ((counts - expected) ** 2 / expected).sum() < 24.3
    uniform = counts.sum() / 8
    assert ((uniform - expected) ** 2 / expected).sum() > 100


def test_importance_weights_by_hand():
    replay = replay_with_priorities(np.array([0.0, 1.0, 3.0, 1.0]))
    indices, weights = replay.sample(64)
    probability = replay.probabilities()[0][indices[0]]
    raw = (4 * probability) ** -0.9
    np.testing.assert_allclose(weights[0], raw / raw.max(), rtol=1e-6)
    assert weights.max() == 1.0


def test_tree_sums_stay_consistent_after_many_updates_with_duplicates():
    replay = replay_with_priorities(np.zeros(300), seeds=(0, 1))
    rng = np.random.default_rng(0)
    for _ in range(200):
        indices, _ = replay.sample(32)
        replay.update(indices, rng.normal(size=indices.shape))
    leaves = replay.priorities()[:, :300]
    np.testing.assert_allclose(replay.total()[:, 0], leaves.sum(axis=1))
    rebuilt = PrioritisedReplay(300, replay.rngs)
    rebuilt.load_state_dict(replay.state_dict())
    assert np.array_equal(rebuilt.tree, replay.tree)  # a checkpoint's priorities rebuild the same tree
    assert not np.allclose(leaves[0], leaves[1])  # the seeds' trees are independent
