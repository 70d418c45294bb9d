"""The paper report's sections on hand-made results tables: the numbers are the table's, and a
claim agrees or contradicts only where the seeds' ranges are apart (ties, overlaps and single
seeds: "cannot tell")."""

import pandas as pd
import pytest

from pipelines.studies.paper_report import CANNOT_TELL, _figure3, _table6, _table7

PHYSICIAN = {"physician_wdr": 9.5, "physician_estimated_mortality": 0.14, "physician_true_mortality": 0.13}


def cells(block: str, rows: list[tuple], **settings) -> pd.DataFrame:
    """One results row per (algo, reward, seed, wdr, true mortality), the other columns fixed."""
    frame = pd.DataFrame(rows, columns=["algo", "reward", "seed", "wdr", "true_mortality"])
    defaults = {"noise": 0.0, "eta1": 0.3, "eta2": 0.7, "episodic": "terminal"}
    return frame.assign(
        blocks=block,
        setting=[f"s{index}" for index in range(len(frame))],
        paper_wdr=frame["wdr"] + 1,
        ess=12.0,
        estimated_mortality=0.1,
        status="ok",
        **{**defaults, **settings},
        **PHYSICIAN,
    )


def figure3(
    ours: list[float], theirs: list[float], ours_mortality=(0.10, 0.11), theirs_mortality=(0.12, 0.13)
):
    rows = [("d3qn-ec", "preference", seed, wdr, ours_mortality[seed]) for seed, wdr in enumerate(ours)]
    rows += [("d3qn-ec", "hand", seed, wdr, theirs_mortality[seed]) for seed, wdr in enumerate(theirs)]
    return _figure3(cells("figure3", rows))


def line(text: str, start: str) -> str:
    (found,) = [row for row in text.splitlines() if row.startswith(start)]
    return found


def test_figure3_shows_the_table_s_numbers():
    text = figure3([10.0, 10.4], [9.0, 9.2])
    assert line(text, "| Ours") == (
        "| Ours (D3QN-EC, preference reward) | d3qn-ec / preference | 2 | 10.20 +- 0.28 | 11.20 +- 0.28 | 12 "
        "| 10.0% | 10.5% | WDR 13.15 +- 0.68, est. mortality 6.53% |"
    )
    assert line(text, "| D3QN-EC").startswith(
        "| D3QN-EC | d3qn-ec / hand | 2 | 9.10 +- 0.14 | 10.10 +- 0.14 | 12 |"
    )
    assert line(text, "| physician").startswith(
        "| physician | logged actions | - | 9.50 (observed) | - | - | 14.0% | 13.0% |"
    )


def test_figure3_claims_agree_or_contradict_only_where_the_seeds_are_apart():
    apart = figure3([10.0, 10.4], [9.0, 9.2])
    assert line(apart, "- Ours better than D3QN-EC on WDR").endswith(
        "(10.20 vs 9.10): **agrees** with the paper."
    )
    assert line(apart, "- Ours above the physicians").endswith("**agrees**.")  # 10.0 and 10.4 > 9.5
    assert line(apart, "- Ours lowers mortality").endswith("**agrees** with the paper's direction.")  # < 13%
    assert "(ours, as the paper claims)" in line(apart, "- The lowest true mortality")
    below = figure3([8.0, 8.4], [9.0, 9.2])
    assert line(below, "- Ours better than D3QN-EC on WDR").endswith(
        "**contradicts** the paper (its WDR: 13.15 vs 12.35)."
    )
    assert line(below, "- Ours above the physicians").endswith("**contradicts** the paper.")
    overlapping = figure3([9.0, 10.4], [9.2, 9.4], ours_mortality=(0.12, 0.14), theirs_mortality=(0.13, 0.15))
    assert line(overlapping, "- Ours better than D3QN-EC on WDR").endswith(f"(9.70 vs 9.30): {CANNOT_TELL}.")
    assert line(overlapping, "- Ours above the physicians").endswith(f"{CANNOT_TELL}.")  # 9.0 < 9.5 < 10.4
    assert line(overlapping, "- Ours lowers mortality").endswith(f"{CANNOT_TELL}.")  # 12% < 13% < 14%
    assert line(overlapping, "- The lowest true mortality") == (
        f"- The lowest true mortality of the methods: {CANNOT_TELL} "
        "(Ours (D3QN-EC, preference reward), D3QN-EC are not apart)."
    )


def test_one_seed_carries_no_direction():
    single = figure3([12.0], [9.0], ours_mortality=(0.05,), theirs_mortality=(0.2,))
    assert line(single, "- Ours better than D3QN-EC on WDR").endswith(f"{CANNOT_TELL}.")
    assert line(single, "- Ours above the physicians").endswith(f"{CANNOT_TELL}.")


def table7(rows: list[tuple]) -> str:
    frames = [
        cells("table7", [("d3qn-ec", "preference", seed, wdr, 0.1)], eta1=eta1, eta2=eta2)
        for eta1, eta2, seed, wdr in rows
    ]
    return _table7(pd.concat(frames, ignore_index=True))


def test_table7_rows_and_a_clear_best():
    text = table7([(0.3, 0.7, 0, 11.0), (0.3, 0.7, 1, 11.2), (0.1, 0.9, 0, 9.0), (0.1, 0.9, 1, 9.4)])
    assert line(text, "| (0.1, 0.9)").startswith(
        "| (0.1, 0.9) | 2 | 9.20 +- 0.28 | 10.20 +- 0.28 | 12 | 10.0% | 10.0% | 12.08 +- 0.61 |"
    )
    assert "Our best WDR at (0.3, 0.7): **as in** the paper (0.3, 0.7)." in text
    worse = table7([(0.3, 0.7, 0, 9.0), (0.3, 0.7, 1, 9.2), (0.1, 0.9, 0, 11.0), (0.1, 0.9, 1, 11.4)])
    assert "Our best WDR at (0.1, 0.9): **not** the paper's best (0.3, 0.7)." in worse


def test_table7_ties_and_overlaps_cannot_tell():
    # the review's case: one-seed rows equal to (0.3, 0.7)'s seed 0, which averages in a lower seed 1
    uneven = table7([(0.3, 0.7, 0, 10.32), (0.3, 0.7, 1, 9.91), (0.1, 0.9, 0, 10.32), (0.2, 0.8, 0, 10.32)])
    assert f"Our best WDR: {CANNOT_TELL} ((0.1, 0.9), (0.2, 0.8), (0.3, 0.7) are not apart)." in uneven
    overlapping = table7([(0.3, 0.7, 0, 10.0), (0.3, 0.7, 1, 11.0), (0.1, 0.9, 0, 10.5), (0.1, 0.9, 1, 11.5)])
    assert f"Our best WDR: {CANNOT_TELL} ((0.1, 0.9), (0.3, 0.7) are not apart)." in overlapping
    same = table7([(0.3, 0.7, 0, 10.0), (0.1, 0.9, 0, 10.0)])
    assert "Every (eta1, eta2) gives the same policy" in same and "Our best WDR" not in same


@pytest.mark.parametrize(
    "one_step, accumulated, words",
    [
        ([0.15, 0.16], [0.10, 0.11], "the accumulated return is better, **as in** the paper."),
        ([0.10, 0.11], [0.15, 0.16], "the accumulated return is **not** better (the paper: it is)."),
        ([0.10, 0.16], [0.12, 0.13], CANNOT_TELL + "."),
        ([0.132], [0.128], CANNOT_TELL + "."),
    ],
)
def test_table6_says_the_direction_only_where_the_seeds_are_apart(one_step, accumulated, words):
    frames = [
        cells(
            "table6",
            [("d3qn-ec", "rrd-biased", seed, 10.0, value) for seed, value in enumerate(values)],
            episodic=episodic,
        )
        for episodic, values in (("terminal", one_step), ("hand-sum", accumulated))
    ]
    text = _table6(pd.concat(frames, ignore_index=True), n_samples=4)
    one, many = 100 * sum(one_step) / len(one_step), 100 * sum(accumulated) / len(accumulated)
    assert line(text, "rrd-biased:") == (
        f"rrd-biased: true mortality {one:.1f}% on the one-step return, {many:.1f}% on the accumulated one: {words}"
    )
    assert line(text, "| rrd-biased | hand-sum |").startswith(
        f"| rrd-biased | hand-sum | {len(accumulated)} | 10.00"
    )
