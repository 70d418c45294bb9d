"""How accurate each off-policy estimator was where the truth is known: the OPE study writes its
metric table (per estimator and form: Spearman, regret, coverage over its zoo) beside its report,
OUT/data/ope_metrics.csv with the world it measured; evaluate reads the project's tables for its
headline estimator and form, so its report says how often that estimator was right on each world
(`trust_line`)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from pipelines.run.artifacts import write_table

ROOT = Path(__file__).resolve().parents[2]
TABLE = Path("data") / "ope_metrics.csv"
# each world's OPE report folder in this repository (`sepsis-rl study ope --out`)
MEASURED = {"the simulator": ROOT / "reports", "ICU-Sepsis": ROOT / "reports" / "icu_sepsis"}
MIN_SPEARMAN, MAX_REGRET, MIN_COVERAGE = 0.8, 1.0, 0.9  # the OPE study's criteria (regret in points)
GOALS = "goals: Spearman >= 0.8, regret <= 1 point, 95% coverage >= 90%"


def write_metrics(out: Path, world: str, metrics: pd.DataFrame) -> Path:
    """The study's metric table, with its world, beside its report in `out`."""
    return write_table(out / TABLE, metrics.assign(world=world))


def measured(estimator: str, form: str, folders: dict[str, Path] = MEASURED) -> dict[str, dict | None]:
    """Per world, the metric row of `estimator` (an OPE study row name: `wdr`, `wdr_refit`, ...) in
    `form` (`PolicyForm.describe()`), or None where that world's table is missing or lacks it."""
    found: dict[str, dict | None] = {}
    for world, folder in folders.items():
        path = folder / TABLE
        rows = pd.read_csv(path) if path.is_file() else pd.DataFrame(columns=["estimator", "form"])
        match = rows[(rows["estimator"] == estimator) & (rows["form"] == form)]
        found[world] = match.iloc[0].to_dict() if len(match) else None
    return found


def trust_line(label: str, form: str, accuracy: dict[str, dict | None]) -> str:
    """One sentence: the estimator's measured accuracy on each world, or that it was not measured."""
    parts = []
    for world, row in accuracy.items():
        if row is None:
            parts.append(f"on {world} not measured")
            continue
        coverage = (
            f"{100 * row['coverage']:.0f}% (of {int(row['intervals'])})"
            if pd.notna(row.get("coverage"))
            else "n/a"
        )
        missed = [
            goal
            for goal, met in (
                ("Spearman", row["spearman"] >= MIN_SPEARMAN),
                ("regret", row["regret"] <= MAX_REGRET),
                ("coverage", pd.notna(row.get("coverage")) and row["coverage"] >= MIN_COVERAGE),
            )
            if not met
        ]
        parts.append(
            f"on {world} Spearman {row['spearman']:.2f}, regret {row['regret']:.1f} points, coverage {coverage} "
            f"over {int(row['zoo'])} policies: "
            + (f"missed {', '.join(missed)}" if missed else "every goal met")
        )
    return (
        f"{label} of the {form} form against a known truth (`sepsis-rl study ope`; {GOALS}): "
        + "; ".join(parts)
        + ". Where it missed a goal there, read its verdicts here with that much less trust."
    )
