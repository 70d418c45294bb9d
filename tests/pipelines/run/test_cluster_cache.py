"""The run's k-means cache: fitted once per (states, k, seed, iterations), read back equal."""

import numpy as np

from pipelines.run import cluster_cache
from pipelines.run.artifacts import RunFolder
from pipelines.run.cluster_cache import cached_clustering, clustering_key
from sepsis_rl.policy.support import fit_clusters


def states(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(60, 3)).astype(np.float32)


def test_the_key_changes_with_the_states_k_seed_and_iterations():
    key = clustering_key(states(), 5, 0, 100)
    assert clustering_key(states(), 5, 0, 100) == key
    changed = states()
    changed[7, 1] += 1e-3
    assert clustering_key(changed, 5, 0, 100) != key
    assert clustering_key(states().astype(np.float64), 5, 0, 100) != key
    assert clustering_key(states().reshape(30, 6), 5, 0, 100) != key
    assert len({key, clustering_key(states(), 6, 0, 100), clustering_key(states(), 5, 1, 100)}) == 3
    assert clustering_key(states(), 5, 0, 50) != key


def test_a_second_clustering_is_read_from_the_cache_equal_to_a_fit(tmp_path, monkeypatch):
    fits = []

    def counted_fit(*args):
        fits.append(args[1:])
        return fit_clusters(*args)

    monkeypatch.setattr(cluster_cache, "fit_clusters", counted_fit)
    run = RunFolder(tmp_path / "run")
    first = cached_clustering(run)(states(), 5, 0)
    second = cached_clustering(run)(states(), 5, 0)  # another stage's clustering, the same run
    assert fits == [(5, 0, 100)]
    expected = fit_clusters(states(), 5, 0)
    for fitted, cached, direct in zip(first, second, expected):
        assert cached.dtype == direct.dtype and np.array_equal(cached, direct)
        assert np.array_equal(fitted, direct)
    cached_clustering(run)(states(), 5, 2)  # another seed: fitted, and kept beside the first
    cached_clustering(run)(states(), 5, 0)
    assert fits == [(5, 0, 100), (5, 2, 100)]
    cached_clustering(run)(states(1), 5, 0)  # other states: fitted again
    assert fits == [(5, 0, 100), (5, 2, 100), (5, 0, 100)]
