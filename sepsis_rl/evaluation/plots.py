"""Figures of the evaluation: the action distributions of Figure 4, the mortality curve of Figure 6,
and the reliability diagram of the KNN physician policy.

Each function returns a matplotlib Figure (built without pyplot, so no global state and no
display); the pipeline saves it. Actions are 5 * iv_bin + vaso_bin, so an action's heatmap cell is
(row iv_bin, column vaso_bin).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from sepsis_rl.actions import N_BINS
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


def action_heatmaps(counts_by_policy: dict[str, np.ndarray]) -> Figure:
    """Figure 4, lower: one 5 x 5 IV x vasopressor heatmap per policy, each with its colour bar
    (so 2 axes per policy)."""
    figure = Figure(figsize=(4.6 * len(counts_by_policy), 3.8), layout="constrained")
    panels = figure.subplots(1, len(counts_by_policy), squeeze=False)[0]
    for axes, (name, counts) in zip(panels, counts_by_policy.items()):
        grid = np.asarray(counts).reshape(N_BINS, N_BINS)  # row = iv_bin, column = vaso_bin
        image = axes.imshow(grid, origin="lower", cmap="viridis")
        figure.colorbar(image, ax=axes, fraction=0.046)
        axes.set_xticks(range(N_BINS))
        axes.set_yticks(range(N_BINS))
        axes.set_xlabel("vasopressor bin")
        axes.set_ylabel("IV fluid bin")
        axes.set_title(name)
    return figure


def mortality_curve_plot(curve: MortalityCurve, values_by_policy: dict[str, float]) -> Figure:
    """Figure 6: real mortality per return bin, with each policy's estimated value marked (one axes)."""
    figure = Figure(figsize=(6, 4), layout="constrained")
    axes = figure.add_subplot()
    filled = curve.patients > 0
    axes.plot(
        curve.bin_centres[filled], curve.mortality[filled], marker="o", color="black", label="test stays"
    )
    for index, (name, value) in enumerate(values_by_policy.items()):
        axes.axvline(value, linestyle="--", color=f"C{index}", label=f"{name}: {curve.estimate(value):.1%}")
    axes.set_xlim(curve.bin_edges[0], curve.bin_edges[-1])
    axes.set_ylim(-0.02, 1.02)
    axes.set_xlabel("discounted return")
    axes.set_ylabel("mortality")
    axes.set_title("Return -> mortality (estimated values marked)")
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
