"""Every figure is a valid PNG with the expected panels."""

import numpy as np

from pipelines.run.artifacts import save_figure
from sepsis_rl.evaluation.behaviour import calibration
from sepsis_rl.evaluation.mortality import fit_mortality_curve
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
    figure = action_bar_chart(counts_by_policy())
    assert len(figure.axes) == 1
    assert len(figure.axes[0].patches) == 25 * 3
    assert_png(save_figure(tmp_path / "actions.png", figure))


def test_heatmaps_have_a_panel_and_a_colour_bar_per_policy(tmp_path):
    counts = counts_by_policy()
    figure = action_heatmaps(counts)
    assert len(figure.axes) == 2 * 3
    panel = figure.axes[0]
    image = panel.images[0].get_array()
    assert image.shape == (5, 5)
    # row = IV bin, column = vasopressor bin: action 5 * iv + vaso
    assert image[1, 3] == counts["physician"][5 * 1 + 3]
    titles = {axes.get_title() for axes in figure.axes}
    assert {"physician", "d3qn-ec-preference", "bc"} <= titles
    assert_png(save_figure(tmp_path / "heatmaps.png", figure))


def test_mortality_curve_marks_each_policy(tmp_path):
    curve = fit_mortality_curve(np.array([-14.0, -13.0, 13.0, 14.0]), np.array([1, 1, 0, 0]))
    figure = mortality_curve_plot(curve, {"physician": 0.0, "policy": 10.0})
    assert len(figure.axes) == 1
    assert len(figure.axes[0].lines) == 1 + 2
    assert_png(save_figure(tmp_path / "mortality.png", figure))


def test_reliability_plot_has_the_curve_and_the_counts(tmp_path):
    rng = np.random.default_rng(1)
    probabilities = rng.dirichlet(np.ones(25), size=300)
    figure = reliability_plot(calibration(probabilities, rng.integers(0, 25, size=300)), "KNN, k = 50")
    assert len(figure.axes) == 2
    assert len(figure.axes[0].lines) == 2 and figure.axes[0].get_title() == "KNN, k = 50"
    assert_png(save_figure(tmp_path / "reliability.png", figure))
