"""Column presets: `--columns NAME` reads a known extraction's table without a hand-written map.

A preset names its layout (`input_format`), renames the file's columns to the design's names
(schema.py) and converts the units that differ, checking first that the file is in the unit the
preset expects (an AI Clinician age already in years would otherwise become ~0.2 years).

- `aiclinician`: the MIMICtable of the AI Clinician (Komorowski et al. 2018, MIMIC-III): the
  design's names already, `charttime` in epoch seconds, 4-hour `bloc`s, `input_4hourly`,
  `output_4hourly`, `median_dose_vaso` / `max_dose_vaso`, `mortality_90d`; age in days.
- `mimic4`: the MIMICtable of the public MIMIC-IV port of that extraction (AI-Clinician-MIMICIV):
  `timestep` for `charttime`, `input_step` / `output_step` for the 4-hourly fluids and urine,
  `morta_90` for `mortality_90d`; age in years.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from sepsis_rl.cohort.schema import MIMICTABLE_COLUMNS
from sepsis_rl.errors import UserInputError

if TYPE_CHECKING:
    import pandas as pd

DAYS_PER_YEAR = 365.25


@dataclass(frozen=True)
class UnitConversion:
    """design column = file column * factor, for a file whose median lies in `expected` (its unit)."""

    factor: float
    unit: str  # the file's unit, as the error names it
    expected: tuple[float, float]


@dataclass(frozen=True)
class ColumnPreset:
    name: str
    input_format: str
    renames: dict[str, str] = field(default_factory=dict)  # design name -> the file's column
    conversions: dict[str, UnitConversion] = field(default_factory=dict)  # design name -> conversion

    def renames_in(self, frame: pd.DataFrame) -> dict[str, str]:
        """{file column: design name} for `apply_column_map`: a required column always (so a missing
        one is named as the file calls it), an optional or outcome column where the file has it."""
        return {
            column: design
            for design, column in self.renames.items()
            if design in MIMICTABLE_COLUMNS or column in frame.columns
        }

    def check_format(self, input_format: str) -> None:
        if input_format != self.input_format:
            raise UserInputError(
                f"--columns {self.name}: a {self.input_format} layout; pass --format {self.input_format}"
            )

    def convert_units(self, frame: pd.DataFrame, path: Path) -> pd.DataFrame:
        """The converted columns; a value that is not a number stays as it is, for the reader to name."""
        import pandas as pd  # here, not above: COLUMNS_DESCRIPTION is read by --help, which needs no pandas

        for column, conversion in self.conversions.items():
            if column not in frame.columns:
                continue  # the reader names the missing column
            numbers = pd.to_numeric(frame[column], errors="coerce")
            median = numbers.median()
            low, high = conversion.expected
            if not low <= median <= high:  # NaN (never charted) fails too: nothing to convert
                raise UserInputError(
                    f"{path}: column {column!r}: median {median:g} is not in {conversion.unit} "
                    f"({low:g}..{high:g}), the unit of --columns {self.name}"
                )
            frame[column] = frame[column].where(numbers.isna(), numbers * conversion.factor)
        return frame


COLUMN_PRESETS = {
    preset.name: preset
    for preset in (
        ColumnPreset(
            "aiclinician",
            "mimictable",
            conversions={"age": UnitConversion(1 / DAYS_PER_YEAR, "days", (365.0, 120 * DAYS_PER_YEAR))},
        ),
        ColumnPreset(
            "mimic4",
            "mimictable",
            renames={
                "charttime": "timestep",
                "input_4hourly": "input_step",
                "output_4hourly": "output_step",
                "mortality_90d": "morta_90",
            },
        ),
    )
}


def column_preset(column_map: Path | str | None) -> ColumnPreset | None:
    """The preset that `--columns` names, or None for no map or a TOML file."""
    return None if column_map is None else COLUMN_PRESETS.get(str(column_map))


# the `columns` field's description, shared by every stage that reads a cohort file
COLUMNS_DESCRIPTION = (
    'TOML `design_name = "user column"` renaming the input\'s columns, or a preset for a known '
    f"extraction: {', '.join(COLUMN_PRESETS)}"
)
