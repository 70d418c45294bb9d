"""Support constraints: keep a learned policy to the actions the physicians plausibly take in a state.

Offline, Q(s, a) of an action the physicians (almost) never took in s is an extrapolation that
nothing in the data corrects, and the max of the Bellman target and of the greedy policy seeks out
exactly the over-estimated ones (Fujimoto et al. 2019; Levine et al. 2020). Every Q-learner here
can therefore restrict both the target's max and its greedy action to the supported actions

    allowed(s) = { a : pi_b(a | s) / max_a' pi_b(a' | s) >= threshold }      (threshold 0: every action)

with pi_b estimated by the learner's own behaviour model: an imitation network trained beside the
Q-network (d3qn, d3qn-ec, cql, bcq: BCQ's generative model G, here an option of all of them) or
the action counts of the state's k-means cluster (tabular-q, fqi-rf). The relative form keeps the
physicians' most common action always allowed, so no state is ever left without an action.
"""

from __future__ import annotations

import math
import warnings
from typing import Callable

import numpy as np
import torch
from sklearn.cluster import KMeans
from sklearn.exceptions import ConvergenceWarning


def allowed_from_logits(logits: torch.Tensor, threshold: float) -> torch.Tensor:
    """pi_b(a|s) / max pi_b(.|s) >= threshold from behaviour logits (a ratio of softmaxes is the exp of
    the logits' difference); bool, the shape of `logits`."""
    if threshold <= 0:
        return torch.ones_like(logits, dtype=torch.bool)
    return (logits - logits.max(dim=-1, keepdim=True).values) >= math.log(threshold)


def allowed_from_counts(counts: np.ndarray, threshold: float) -> np.ndarray:
    """count(c, a) / max_a' count(c, a') >= threshold per row of counts [K, A]; an action never seen
    is never allowed, unless the row has no counts at all (then every action is)."""
    counts = np.asarray(counts, dtype=np.float64)
    largest = counts.max(axis=1, keepdims=True)
    allowed = (counts > 0) & (counts >= threshold * largest)
    return np.where(largest > 0, allowed, True)


def restrict(values: np.ndarray, allowed: np.ndarray | None) -> np.ndarray:
    """Q-values with -inf where the action is not allowed (unchanged when `allowed` is None)."""
    return values if allowed is None else np.where(allowed, values, -np.inf)


KMEANS_ITERATIONS = 100  # most Lloyd iterations of a k-means unless a learner's config says otherwise


def fit_clusters(
    states: np.ndarray, n_clusters: int, seed: int, max_iter: int = KMEANS_ITERATIONS
) -> tuple[np.ndarray, np.ndarray]:
    """k-means of the states (one init, seeded): the centres [K, D] float64 and each row's cluster [N].
    The learners that cluster (d3qn-ec's memory, tabular-q, fqi-rf's support) take a `Clustering`
    of this signature, this function by default, so that a pipeline can serve the same k-means
    from a cache instead of fitting it again."""
    kmeans = KMeans(n_clusters=min(n_clusters, len(states)), n_init=1, max_iter=max_iter, random_state=seed)
    with warnings.catch_warnings():  # fewer distinct states than clusters leaves some empty: harmless here
        warnings.simplefilter("ignore", ConvergenceWarning)
        clusters = kmeans.fit_predict(np.asarray(states, dtype=np.float64))
    return kmeans.cluster_centers_, clusters


# fit_clusters' signature: (states, n_clusters, seed, max_iter=KMEANS_ITERATIONS) -> (centres [K, D], clusters [N])
Clustering = Callable[..., tuple[np.ndarray, np.ndarray]]


def nearest_centre(states: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """The index of the nearest centre (Euclidean) of each state."""
    states = np.asarray(states, dtype=np.float64)
    centres = np.asarray(centres, dtype=np.float64)
    distances = (states**2).sum(1, keepdims=True) - 2 * states @ centres.T + (centres**2).sum(1)
    return np.argmin(distances, axis=1)


def action_counts(clusters: np.ndarray, actions: np.ndarray, n_clusters: int, n_actions: int) -> np.ndarray:
    """How often each action was taken in each cluster: [K, A] float64."""
    pair = np.asarray(clusters) * n_actions + np.asarray(actions)
    return (
        np.bincount(pair, minlength=n_clusters * n_actions).reshape(n_clusters, n_actions).astype(np.float64)
    )
