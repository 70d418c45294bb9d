"""Markdown for the reports: the one table writer and the number formats every report shares."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence


def markdown_table(header: Sequence[object], rows: Iterable[Sequence[object]], align: str = "") -> str:
    """A markdown table: `header`, its rule, then one line per row, every cell shown with str().
    `align` has one letter per column, `l` for a left (`---`) and `r` for a right (`---:`) column;
    columns past its end are left."""
    rule = ["---:" if letter == "r" else "---" for letter in align.ljust(len(header), "l")]
    return "\n".join("| " + " | ".join(str(cell) for cell in line) + " |" for line in (header, rule, *rows))


def percent(value: float | None, missing: str = "n/a") -> str:
    """100 * value with one decimal and a % sign (0.1234 -> `12.3%`); `missing` for None, NaN or inf."""
    return missing if value is None or not math.isfinite(value) else f"{100 * value:.1f}%"


def number(value: float | None, digits: int = 2, missing: str = "n/a") -> str:
    """`value` with `digits` decimals; `missing` for None, NaN or inf."""
    return missing if value is None or not math.isfinite(value) else f"{value:.{digits}f}"
