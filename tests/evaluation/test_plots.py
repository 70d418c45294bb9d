"""Every figure is a valid PNG with the expected panels."""

import numpy as np

from pipelines.run.artifacts import save_figure
from sepsis_rl.actions import IV_FLUID, VASOPRESSOR
from sepsis_rl.evaluation.behaviour import calibration
from sepsis_rl.evaluation.mortality import estimated_mortality, fit_mortality_curve
from sepsis_rl.evaluation.plots import (
    action_bar_chart,
    action_counts,
    action_heatmaps,
    mortality_curve_plot,
    reliability_plot,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def counts_by_policy():
    rng = np.random.default_rng(0)
    return {
        name: action_counts(rng.integers(0, 25, size=200))
        for name in ("physician", "d3qn-ec-preference", "bc")
    }


def assert_png(path):
    assert path.read_bytes()[:8] == PNG_SIGNATURE and path.stat().st_size > 1000


def test_action_counts():
    assert action_counts(np.array([0, 24, 24, 7])).tolist() == [1] + [0] * 6 + [1] + [0] * 16 + [2]


def test_bar_chart_has_one_axes_with_a_bar_per_action_and_policy(tmp_path):
    counts = counts_by_policy()
    figure = action_bar_chart(counts)
    assert len(figure.axes) == 1
    bars = figure.axes[0].patches
    assert len(bars) == 25 * 3
    # policy by policy, action by action: each bar's height is the count, beside its action's tick
    for index, name in enumerate(counts):
        group = bars[25 * index : 25 * (index + 1)]
        assert [bar.get_height() for bar in group] == counts[name].tolist()
        centres = np.array([bar.get_x() + bar.get_width() / 2 for bar in group])
        np.testing.assert_allclose(centres - np.arange(25), (index - 1) * 0.8 / 3)
    assert_png(save_figure(tmp_path / "actions.png", figure))


IV_EDGES = np.array([50.0, 180.4, 530.0])
VASO_EDGES = np.array([0.04, 0.125, 0.3])


def test_heatmaps_share_one_labelled_colour_scale_and_show_doses(tmp_path):
    counts = counts_by_policy()
    counts["bc"] = counts["bc"] * 3  # one panel with far larger counts
    figure = action_heatmaps(
        counts,
        IV_FLUID.bin_ranges(IV_EDGES),
        VASOPRESSOR.bin_ranges(VASO_EDGES),
        counted="test steps",
        title="greedy actions",
    )
    *panels, colour_bar = figure.axes
    assert len(panels) == 3 and colour_bar.get_ylabel() == "test steps"
    image = panels[0].images[0].get_array()
    assert image.shape == (5, 5)
    # row = IV bin, column = vasopressor bin: action 5 * iv + vaso
    assert image[1, 3] == counts["physician"][5 * 1 + 3]
    largest = counts["bc"].max()
    assert all(panel.images[0].get_clim() == (0, largest) for panel in panels)
    assert [panel.get_title() for panel in panels] == ["physician", "d3qn-ec-preference", "bc"]
    panel = panels[0]
    assert [tick.get_text() for tick in panel.get_yticklabels()] == [
        "none",
        "≤50",
        "50-180",
        "180-530",
        ">530",
    ]
    assert [tick.get_text() for tick in panel.get_xticklabels()] == [
        "none",
        "≤0.04",
        "0.04-0.12",
        "0.12-0.30",
        ">0.30",
    ]
    assert panel.get_ylabel() == "IV fluid (mL per 4 h)" and panel.get_xlabel() == "vasopressor (mcg/kg/min)"
    assert figure.get_suptitle() == "greedy actions"
    assert_png(save_figure(tmp_path / "heatmaps.png", figure))


def test_mortality_plot_reads_values_off_the_map_it_is_given(tmp_path):
    # terminal returns: a degenerate curve, whose interpolation is not the map in use
    returns = np.array([-14.0, -13.0, 13.0, 14.0, 14.5, 12.5])
    died = np.array([1, 1, 0, 0, 0, 0])
    curve = fit_mortality_curve(returns, died)

    def mortality_of(value):
        return float(estimated_mortality("linear", returns, died, value)[0])

    values = {"physician": float(returns.mean()), "policy": 10.0, "broken": -37.98}
    figure = mortality_curve_plot(curve, "linear", mortality_of, values, impossible=["broken"])
    axes = figure.axes[0]
    legend = [text.get_text() for text in axes.get_legend().get_texts()]
    assert legend[1] == "linear map"
    assert legend[2:] == [
        f"physician: {values['physician']:.2f} -> {mortality_of(values['physician']):.1%}",
        f"policy: 10.00 -> {mortality_of(10.0):.1%}",
        f"broken: -37.98 -> {mortality_of(-37.98):.1%} (impossible value)",
    ]
    assert f"{curve.estimate(10.0):.1%}" != f"{mortality_of(10.0):.1%}"  # the curve would say otherwise
    points, mapping, *marks = axes.lines
    filled = curve.patients > 0
    np.testing.assert_allclose(points.get_xdata(), curve.bin_centres[filled])
    np.testing.assert_allclose(points.get_ydata(), curve.mortality[filled])
    np.testing.assert_allclose(mapping.get_ydata(), [mortality_of(x) for x in mapping.get_xdata()])
    assert [mark.get_xdata()[0] for mark in marks] == list(values.values())  # one vertical line per policy
    assert axes.get_xlim()[0] <= -37.98  # the impossible value is drawn, not cut off
    assert_png(save_figure(tmp_path / "mortality.png", figure))


def test_reliability_plot_has_the_curve_and_the_counts(tmp_path):
    rng = np.random.default_rng(1)
    probabilities = rng.dirichlet(np.ones(25), size=300)
    result = calibration(probabilities, rng.integers(0, 25, size=300))
    figure = reliability_plot(result, "KNN, k = 50")
    assert len(figure.axes) == 2
    assert len(figure.axes[0].lines) == 2 and figure.axes[0].get_title() == "KNN, k = 50"
    diagonal, curve = figure.axes[0].lines
    assert list(diagonal.get_xdata()) == [0, 1] and list(diagonal.get_ydata()) == [0, 1]
    filled = result.pairs > 0
    np.testing.assert_allclose(curve.get_xdata(), result.predicted[filled])
    np.testing.assert_allclose(curve.get_ydata(), result.observed[filled])
    assert [bar.get_height() for bar in figure.axes[1].patches] == result.pairs.tolist()
    assert_png(save_figure(tmp_path / "reliability.png", figure))
