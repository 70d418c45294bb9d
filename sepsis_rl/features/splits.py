"""Train / val / test split by stay, seeded and stratified by outcome: a stay is in exactly one
split, and each split's mortality is the cohort's up to rounding."""

from __future__ import annotations

import numpy as np

from sepsis_rl.errors import UserInputError

SPLIT_NAMES = ("train", "val", "test")


def split_stays(
    stay_ids: np.ndarray, outcome: np.ndarray, fractions: tuple[float, float, float], seed: int
) -> dict[str, np.ndarray]:
    """{split: sorted stay ids}. Within each outcome class the stays are shuffled with `seed` and cut
    at round(n * train) and round(n * (train + val))."""
    stay_ids = np.asarray(stay_ids)
    outcome = np.asarray(outcome)
    if len(np.unique(stay_ids)) != len(stay_ids):
        raise ValueError("split_stays: stay ids must be unique")
    if min(fractions) < 0 or abs(sum(fractions) - 1) > 1e-9:
        raise UserInputError(f"split fractions {fractions}: must be >= 0 and sum to 1")
    rng = np.random.default_rng(seed)
    parts: dict[str, list[np.ndarray]] = {name: [] for name in SPLIT_NAMES}
    for label in np.unique(outcome):
        members = rng.permutation(np.sort(stay_ids[outcome == label]))
        cuts = np.round(np.cumsum(fractions)[:2] * len(members)).astype(int)
        for name, part in zip(SPLIT_NAMES, np.split(members, cuts)):
            parts[name].append(part)
    return {name: np.sort(np.concatenate(chunks)) for name, chunks in parts.items()}
