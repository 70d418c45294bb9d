"""docs/preprocess.md's table of input units and ranges is the code's."""

import re
from pathlib import Path

from sepsis_rl.cohort.schema import DOSE_BOUNDS
from sepsis_rl.features.transform import CLIP_BOUNDS

PREPROCESS_DOCS = Path(__file__).resolve().parents[2] / "docs" / "preprocess.md"
ROW = re.compile(r"^\| `(?P<column>\w+)` \| (?P<unit>[^|]+) \| (?P<low>-?[\d.]+) to (?P<high>-?[\d.]+) \|$")


def test_every_feature_and_dose_is_documented_with_its_unit_and_range():
    documented = {
        match["column"]: (float(match["low"]), float(match["high"]), match["unit"])
        for match in map(ROW.match, PREPROCESS_DOCS.read_text().splitlines())
        if match
    }
    in_code = CLIP_BOUNDS | {column: (0, high, unit) for column, (high, unit) in DOSE_BOUNDS.items()}
    assert documented == in_code
