"""The KNN physician policy of a run, searched once per split and cached in the run folder.

pi_b of a split is a property of the data, not of the policy evaluated: the neighbour counts of
each split's states are computed once and kept in `DIR/eval/.cache/pi_b-<split>-<key>.npz`, the
key hashing the transform file, the train table, the split's table, the k counted and the cache
format (pipelines/run/run_cache.py: any change gives a new key, so a stale cache is never read; the
older file of that split is removed when the new one is written). Every policy, form and estimator of every later
`evaluate` (and `train-policy --select`) reads the same counts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipelines.run.artifacts import RunFolder
from pipelines.run.progress import progress_bar
from pipelines.run.run_cache import cache_key, cached_arrays
from sepsis_rl.data.views import LoggedSteps
from sepsis_rl.errors import UserInputError
from sepsis_rl.evaluation.behaviour import (
    KNNBehaviourPolicy,
    NeighbourSelection,
    probabilities_from_counts,
    select_n_neighbors,
)
from sepsis_rl.evaluation.config import PAPER_N_NEIGHBORS, KNNBehaviourConfig

CACHE_FORMAT = 1  # bump when what the cache holds changes meaning


@dataclass
class RunPhysician:
    """The fitted KNN physician of a run (train states at the chosen k), its selection on val, and
    the cached neighbour counts of each split at the chosen k and the paper's."""

    run: RunFolder
    policy: KNNBehaviourPolicy
    selection: NeighbourSelection
    quiet: bool = True
    _read: dict[str, dict[int, np.ndarray]] = field(default_factory=dict, repr=False)  # split -> counts by k

    @property
    def n_neighbors(self) -> int:
        return self.selection.n_neighbors

    def counts(self, split: str, steps: LoggedSteps, k: int | None = None) -> np.ndarray:
        """[rows, 25] N(a|s) of the split's states at k (default: the chosen k), from the cache."""
        if split not in self._read:
            ks = _split_ks(self.n_neighbors, len(self.policy.actions_))
            self._read[split] = cached_counts(self.run, split, steps, self.policy, ks, self.quiet)
        return self._read[split][k or self.n_neighbors]

    def probabilities(self, split: str, steps: LoggedSteps) -> np.ndarray:
        """pi_b(. | s) of every row of the split, [rows, 25] (floored, renormalised)."""
        return probabilities_from_counts(
            self.counts(split, steps), self.n_neighbors, self.policy.config.probability_floor
        )


def fit_run_physician(
    run: RunFolder,
    train: LoggedSteps,
    val: LoggedSteps,
    config: KNNBehaviourConfig,
    device: str = "cpu",
    quiet: bool = True,
) -> RunPhysician:
    """Index train, choose k on val (or keep the fixed k) from cached val counts, and report both."""
    policy = KNNBehaviourPolicy(config, device=device).fit(train.states, train.actions)
    n_train = len(train.actions)
    ks = sorted({*(config.n_neighbors_grid if config.n_neighbors == "auto" else [config.n_neighbors])})
    if config.n_neighbors == "auto":
        ks = [k for k in ks if k <= n_train]
        if not ks:
            raise UserInputError(f"n_neighbors_grid: every k is more than the {n_train} training states")
    counts_by_k = cached_counts(run, "val", val, policy, ks, quiet)
    selection = select_n_neighbors(counts_by_k, val.actions, config)
    policy.n_neighbors = selection.n_neighbors
    return RunPhysician(run, policy, selection, quiet)


def _split_ks(k: int, n_train: int) -> list[int]:
    """The chosen k and, where train is large enough, the paper's (for `--protocol paper`): one search gives both."""
    return sorted({k, *([PAPER_N_NEIGHBORS] if PAPER_N_NEIGHBORS <= n_train else [])})


def cached_counts(
    run: RunFolder,
    split: str,
    steps: LoggedSteps,
    policy: KNNBehaviourPolicy,
    ks: list[int],
    quiet: bool = True,
) -> dict[int, np.ndarray]:
    """N(a|s) of the split's states at each k, read from the cache or searched once and cached."""

    def search() -> dict[str, np.ndarray]:
        with progress_bar(f"physician (KNN) on {split}", total=len(steps.actions), quiet=quiet) as progress:
            counts = policy.action_counts_by_k(steps.states, ks, progress)
        return {f"k{k}": values.astype(np.int32) for k, values in counts.items()}

    # the transform only where the run has one
    key = cache_key(
        [f"format {CACHE_FORMAT}", f"k {','.join(map(str, sorted(ks)))}"],
        [run.transform, run.split("train"), run.split(split)],
    )
    counts = cached_arrays(run, f"pi_b-{split}", key, search)
    return {k: counts[f"k{k}"] for k in ks}
