"""Arrays computed once from a run's data and kept in `DIR/eval/.cache/`, keyed by what they depend on.

A cached result is `DIR/eval/.cache/<slot>-<key>.npz`: the slot says what it is (the KNN counts of
one split, one FQE fit of one policy and form), the key hashes everything the arrays depend on
(settings, and the SHA-256 of the input files). Any change gives a new key, so a stale file is
never read; the slot's older files are removed when the new one is written. The KNN physician's
counts (pipelines/run/behaviour_cache.py) and the FQE model terms (pipelines/run/fqe_cache.py) use it.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from pipelines.run.artifacts import RunFolder, atomic_path, file_sha256


def cache_key(settings: Iterable[str], files: Iterable[Path]) -> str:
    """16 hex digits of a hash over the settings' lines and each file's name and content hash."""
    parts = list(settings)
    for path in files:
        parts.append(f"{Path(path).name} {file_sha256(path) if Path(path).is_file() else 'absent'}")
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def cached_arrays(
    run: RunFolder, slot: str, key: str, compute: Callable[[], dict[str, np.ndarray]]
) -> dict[str, np.ndarray]:
    """The arrays of `slot` under `key`: read from the cache, or computed, written and returned."""
    arrays = read_cached(run, slot, key)
    if arrays is None:
        arrays = compute()
        write_cached(run, slot, key, arrays)
    return arrays


def read_cached(run: RunFolder, slot: str, key: str) -> dict[str, np.ndarray] | None:
    """The arrays of `slot` under `key`, or None where they are not cached."""
    path = _cached_path(run, slot, key)
    if not path.is_file():
        return None
    with np.load(path) as stored:
        return {name: stored[name] for name in stored.files}


def write_cached(run: RunFolder, slot: str, key: str, arrays: dict[str, np.ndarray]) -> None:
    """Keep `arrays` as `slot` under `key`, removing the slot's files under older keys."""
    path = _cached_path(run, slot, key)
    for stale in path.parent.glob(f"{slot}-*.npz"):
        stale.unlink()
    with atomic_path(path) as temporary, open(temporary, "wb") as handle:
        np.savez_compressed(handle, **arrays)


def _cached_path(run: RunFolder, slot: str, key: str) -> Path:
    return run.eval / ".cache" / f"{slot}-{key}.npz"
