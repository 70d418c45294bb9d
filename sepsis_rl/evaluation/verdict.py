"""What an estimate can say: the returns possible on the data, and the verdict against the physicians.

A policy is called better or worse than the physicians only where the data can carry it: enough
test stays for a bootstrap interval to mean something (`MIN_TEST_STAYS`), an effective sample size
of at least `small_ess_fraction` of them, an estimate inside the returns the data allows, and a
95% interval clear of the physicians'. Otherwise it is "cannot tell", with the first reason that
holds. An interval that touches the physicians' (a tie) or overlaps it is "cannot tell", never
"equal": comparing intervals is not a paired test.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from sepsis_rl.data.views import StepLayout

# Below about 30 stays the percentile bootstrap of a mean under-covers (its resamples hold at most
# the n stays seen, so their spread is the sample's, shrunk by (n - 1) / n, and an outcome of one
# stay in ten, such as a death, is often missing from the sample altogether); with 1 stay every
# resample is that stay and the interval has zero width.
MIN_TEST_STAYS = 30
Rule = Literal["test stays", "ess", "feasible range", "overlap"]  # in the order they are checked


def is_small_ess(ess: float, n_stays: int, small_ess_fraction: float) -> bool:
    """ESS below `small_ess_fraction` of the stays; an undefined ESS (NaN: no stay carries weight) is small."""
    return not ess >= small_ess_fraction * n_stays


def feasible_return_range(rewards: np.ndarray, layout: StepLayout, gamma: float) -> tuple[float, float]:
    """The lowest and highest discounted return a stay of this data can have: every step but the
    last with a reward anywhere in the range the column takes on such steps, the last step anywhere
    within +- its largest magnitude there (a stay can end either way, even where the data holds no
    death), over the stay lengths seen. For the terminal reward (0, then +-15) that is
    +-15 gamma^(T - 1) at the shortest stay's T."""
    rewards = np.asarray(rewards, dtype=np.float64)
    last = np.zeros(len(rewards), dtype=bool)
    last[np.cumsum(layout.lengths) - 1] = True
    before_last = rewards[~last]
    lengths = np.unique(layout.lengths)
    discount_before_last = (1 - gamma ** (lengths - 1)) / (1 - gamma)  # sum_{t < T-1} gamma^t
    discount_last = gamma ** (lengths - 1)
    lowest = before_last.min() if before_last.size else 0.0
    highest = before_last.max() if before_last.size else 0.0
    outcome = np.abs(rewards[last]).max()
    low = discount_before_last * lowest - discount_last * outcome
    high = discount_before_last * highest + discount_last * outcome
    return float(low.min()), float(high.max())


def is_outside(value: float, feasible: tuple[float, float]) -> bool:
    """Outside the feasible range, or undefined (NaN)."""
    return not feasible[0] <= value <= feasible[1]


@dataclass(frozen=True)
class Verdict:
    """A policy against the physicians: "better", "worse" or "cannot tell" (and why not)."""

    comparison: Literal["better", "worse", "cannot tell"]
    rule: Rule | None = None  # the rule it fails, where it cannot tell
    reason: str | None = None  # that rule, with this policy's numbers

    def to_dict(self) -> dict[str, str | None]:
        return {"comparison": self.comparison, "rule": self.rule, "reason": self.reason}


def verdict(
    value: float,
    interval: list[float],
    physician_interval: list[float],
    ess: float,
    n_stays: int,
    small_ess_fraction: float,
    feasible: tuple[float, float],
) -> Verdict:
    """The policy's estimate `value` with its 95% `interval` and `ess` on `n_stays` test stays,
    against the physicians' interval: better or worse only where every rule of the module holds."""
    if n_stays < MIN_TEST_STAYS:
        return Verdict(
            "cannot tell", "test stays", f"{n_stays} test stays; an interval needs at least {MIN_TEST_STAYS}"
        )
    if is_small_ess(ess, n_stays, small_ess_fraction):
        return Verdict("cannot tell", "ess", f"ESS {ess:.1f} < {small_ess_fraction * n_stays:.0f}")
    if is_outside(value, feasible):
        return Verdict(
            "cannot tell",
            "feasible range",
            f"its estimate {value:.2f} lies outside the possible returns [{feasible[0]:.2f}, {feasible[1]:.2f}]",
        )
    low, high = physician_interval
    if not np.all(np.isfinite([*interval, low, high])) or (interval[0] <= high and low <= interval[1]):
        return Verdict("cannot tell", "overlap", "its interval overlaps the physician's")
    return Verdict("better" if interval[0] > high else "worse")
