"""Figures of the evaluation: the action distributions of Figure 4, the mortality curve of Figure 6,
and the reliability diagram of the KNN physician policy.

Each function returns a matplotlib Figure (built without pyplot, so no global state and no
display); the pipeline saves it. Actions are 5 * iv_bin + vaso_bin, so an action's heatmap cell is
(row iv_bin, column vaso_bin).
"""

from __future__ import annotations

from collections.abc import Callable, Collection

import numpy as np
from matplotlib.figure import Figure

from sepsis_rl.actions import IV_FLUID, N_BINS, VASOPRESSOR
from sepsis_rl.evaluation.behaviour import Calibration
from sepsis_rl.evaluation.mortality import MortalityCurve


def action_counts(actions: np.ndarray, n_actions: int = N_BINS * N_BINS) -> np.ndarray:
    """[n_actions] how often each action occurs."""
    return np.bincount(np.asarray(actions, dtype=np.int64), minlength=n_actions)


def action_bar_chart(counts_by_policy: dict[str, np.ndarray]) -> Figure:
    """Figure 4, upper: grouped bars of the 25 actions' counts, one colour per policy (one axes)."""
    figure = Figure(figsize=(12, 4), layout="constrained")
    axes = figure.add_subplot()
    width = 0.8 / len(counts_by_policy)
    positions = np.arange(N_BINS * N_BINS)
    for index, (name, counts) in enumerate(counts_by_policy.items()):
        axes.bar(positions + (index - (len(counts_by_policy) - 1) / 2) * width, counts, width, label=name)
    axes.set_xticks(positions)
    axes.set_xlabel("action (5 x IV bin + vasopressor bin)")
    axes.set_ylabel("test steps")
    axes.set_title("Actions over the test set")
    axes.legend()
    return figure


def action_heatmaps(
    counts_by_policy: dict[str, np.ndarray],
    iv_ranges: list[str],
    vaso_ranges: list[str],
    counted: str,
    title: str,
) -> Figure:
    """Figure 4, lower: one 5 x 5 IV x vasopressor heatmap per policy on one colour scale (0 to the
    largest count of any panel, so colours compare across panels) with one colour bar labelled
    `counted`; the ticks are each bin's dose range (`iv_ranges`, `vaso_ranges`, units in the axis
    labels). Axes: one per policy, then the colour bar's."""
    figure = Figure(figsize=(4 * len(counts_by_policy) + 1.2, 4.2), layout="constrained")
    panels = figure.subplots(1, len(counts_by_policy), squeeze=False)[0]
    largest = max(float(np.max(counts)) for counts in counts_by_policy.values())
    for axes, (name, counts) in zip(panels, counts_by_policy.items()):
        grid = np.asarray(counts).reshape(N_BINS, N_BINS)  # row = iv_bin, column = vaso_bin
        image = axes.imshow(grid, origin="lower", cmap="viridis", vmin=0, vmax=largest)
        axes.set_xticks(range(N_BINS), vaso_ranges, rotation=45, ha="right")
        axes.set_yticks(range(N_BINS), iv_ranges)
        axes.set_xlabel(f"{VASOPRESSOR.name} ({VASOPRESSOR.unit})")
        axes.set_ylabel(f"{IV_FLUID.name} ({IV_FLUID.unit})")
        axes.set_title(name)
    figure.colorbar(image, ax=list(panels), fraction=0.046, label=counted)
    figure.suptitle(title)
    return figure


def mortality_curve_plot(
    curve: MortalityCurve,
    mapping: str,
    mortality_of: Callable[[float], float],
    values_by_policy: dict[str, float],
    impossible: Collection[str] = (),
) -> Figure:
    """Figure 6: real mortality per return bin (points), the map that reads a value as a mortality
    (`mortality_of`, the `mapping` the report uses, drawn as a line) and each policy's value marked
    with the mortality that map gives it; the `impossible` ones (values outside the returns the data
    allows) say so (one axes)."""
    figure = Figure(figsize=(6.5, 4.2), layout="constrained")
    axes = figure.add_subplot()
    filled = curve.patients > 0
    axes.plot(
        curve.bin_centres[filled],
        curve.mortality[filled],
        marker="o",
        linestyle="none",
        color="black",
        label="test stays (30 return bins)",
    )
    low = min(curve.bin_edges[0], *values_by_policy.values())
    high = max(curve.bin_edges[-1], *values_by_policy.values())
    low, high = low - 0.02 * (high - low), high + 0.02 * (high - low)  # a mark at an end stays visible
    grid = np.linspace(low, high, 200)
    axes.plot(grid, [mortality_of(value) for value in grid], color="grey", label=f"{mapping} map")
    for index, (name, value) in enumerate(values_by_policy.items()):
        outside = " (impossible value)" if name in impossible else ""
        label = f"{name}: {value:.2f} -> {mortality_of(value):.1%}{outside}"
        axes.axvline(value, linestyle="--", color=f"C{index}", label=label)
    axes.set_xlim(low, high)
    axes.set_ylim(-0.02, 1.02)
    axes.set_xlabel("discounted return")
    axes.set_ylabel("mortality")
    axes.set_title(f"Return -> mortality ({mapping} map; estimated values marked)")
    axes.legend(fontsize="small")
    return figure


def reliability_plot(calibration: Calibration, title: str) -> Figure:
    """Observed frequency against mean predicted probability per bin (one axes; the diagonal is perfect
    calibration), with the pairs per bin on a log scale beneath (a second axes)."""
    figure = Figure(figsize=(5, 6), layout="constrained")
    curve_axes, count_axes = figure.subplots(2, 1, height_ratios=[3, 1], sharex=True)
    filled = calibration.pairs > 0
    curve_axes.plot([0, 1], [0, 1], linestyle=":", color="grey", label="perfect")
    curve_axes.plot(
        calibration.predicted[filled],
        calibration.observed[filled],
        marker="o",
        color="black",
        label=f"KNN (ECE {calibration.expected_calibration_error:.4f})",
    )
    curve_axes.set_ylabel("observed frequency of the action")
    curve_axes.set_title(title)
    curve_axes.legend(fontsize="small")
    centres = (calibration.bin_edges[:-1] + calibration.bin_edges[1:]) / 2
    count_axes.bar(centres, calibration.pairs, width=np.diff(calibration.bin_edges) * 0.9, color="C0")
    count_axes.set_yscale("log")
    count_axes.set_xlabel("predicted pi_b(a | s)")
    count_axes.set_ylabel("(state, action) pairs")
    count_axes.set_xlim(0, 1)
    return figure
