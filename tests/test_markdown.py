"""The report tables and number formats, on hand cases."""

import math

import numpy as np

from sepsis_rl.markdown import markdown_table, number, percent


def test_a_table_has_its_header_rule_and_rows():
    table = markdown_table(["policy", "mortality", "n"], [["d3qn", "12.3%", 5], ["bc", "", 10]], align="lrr")
    assert table.splitlines() == [
        "| policy | mortality | n |",
        "| --- | ---: | ---: |",
        "| d3qn | 12.3% | 5 |",
        "| bc |  | 10 |",
    ]


def test_columns_past_the_alignment_are_left_and_a_table_may_have_no_rows():
    assert (
        markdown_table(["", "paper", "this run"], [], align="l")
        == "|  | paper | this run |\n| --- | --- | --- |"
    )


def test_percent_and_number_show_missing_values_as_asked():
    assert [percent(0.1234), percent(1), percent(np.float64(0.0005))] == ["12.3%", "100.0%", "0.1%"]
    assert [percent(None), percent(math.nan), percent(math.inf, missing="")] == ["n/a", "n/a", ""]
    assert [number(2.345), number(2.345, 1), number(-0.004, 3)] == ["2.35", "2.3", "-0.004"]
    assert [number(None), number(np.nan, missing="-")] == ["n/a", "-"]
