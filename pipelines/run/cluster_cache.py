"""The k-means of a run's states, fitted once per (states, k, seed, iterations) and cached in the run folder.

d3qn-ec's cluster memory, tabular-q and fqi-rf's support counts cluster the training states with
k-means (sepsis_rl/policy/support.py), a fixed cost of a fit that is the same for every reward,
every later `train-policy` and, where the seed is the memory's, every training seed. Its centres
and labels are kept in `DIR/eval/.cache/kmeans-k<k>-s<seed>-<key>.npz` (pipelines/run/run_cache.py),
the key hashing the states' bytes, shape and dtype with k, the seed and the iterations: other
states, k, seed or iterations give another key, so a stale clustering is never read.
"""

from __future__ import annotations

import hashlib

import numpy as np

from pipelines.run.artifacts import RunFolder
from pipelines.run.run_cache import cache_key, cached_arrays
from sepsis_rl.policy.support import KMEANS_ITERATIONS, Clustering, fit_clusters

CACHE_FORMAT = 1  # bump when what the cache holds changes meaning


def clustering_key(states: np.ndarray, n_clusters: int, seed: int, max_iter: int) -> str:
    """The cache key of the k-means of `states` with these settings."""
    states = np.ascontiguousarray(states)
    digest = hashlib.sha256(states.view(np.uint8)).hexdigest()
    return cache_key(
        [
            f"format {CACHE_FORMAT}",
            f"states {states.dtype} {states.shape} {digest}",
            f"k {n_clusters}",
            f"seed {seed}",
            f"max_iter {max_iter}",
        ],
        [],
    )


def cached_clustering(run: RunFolder) -> Clustering:
    """fit_clusters, read from the run's cache where the same k-means was fitted before."""

    def clustering(
        states: np.ndarray, n_clusters: int, seed: int, max_iter: int = KMEANS_ITERATIONS
    ) -> tuple[np.ndarray, np.ndarray]:
        def fit() -> dict[str, np.ndarray]:
            centres, clusters = fit_clusters(states, n_clusters, seed, max_iter)
            return {"centres": centres, "clusters": clusters}

        key = clustering_key(states, n_clusters, seed, max_iter)
        arrays = cached_arrays(run, f"kmeans-k{n_clusters}-s{seed}", key, fit)
        return arrays["centres"], arrays["clusters"]

    return clustering
