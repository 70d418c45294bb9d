"""SOFA per 4-hour step from raw values (Vincent et al. 1996, the six organ systems).

Approximations, forced by what the features hold:
- Respiration uses `PaO2_FiO2` (mmHg); scores 3-4 need mechanical ventilation (`mechvent` > 0 in
  the step), without it the score is capped at 2.
- Cardiovascular has a single norepinephrine-equivalent vasopressor dose (mcg/kg/min): > 0.1 scores
  4, any lower dose 3, MAP < 70 mmHg without vasopressor 1. Score 2 (dopamine <= 5 or dobutamine)
  cannot be told apart and is never given.
- Renal is the worse of creatinine (mg/dL) and urine output, the step's urine (mL per 4 h) times 6
  standing for mL/day; a step with no urine charted is scored on creatinine alone.
- Values are the step means after clipping, carry-forward and imputation (so a missing lab scores
  like the training median, not like a normal value).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

SOFA_INPUTS = (
    "PaO2_FiO2",
    "mechvent",
    "Platelets_count",
    "Total_bili",
    "MeanBP",
    "vaso_dose",
    "GCS",
    "Creatinine",
    "urine_output",
)


def _score_below(values: np.ndarray, thresholds: tuple[float, float, float, float]) -> np.ndarray:
    """4, 3, 2, 1 for values below thresholds[0], [1], [2], [3] (ascending), else 0."""
    return 4 - np.searchsorted(np.asarray(thresholds), values, side="right").clip(0, 4)


def _score_at_least(values: np.ndarray, thresholds: tuple[float, float, float, float]) -> np.ndarray:
    """1, 2, 3, 4 for values >= thresholds[0], [1], [2], [3] (ascending), else 0."""
    return np.searchsorted(np.asarray(thresholds), values, side="right")


def sofa_components(values: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The six organ scores (int64, 0-4 each) of every step."""
    pao2_fio2 = np.asarray(values["PaO2_FiO2"], dtype=np.float64)
    ventilated = np.asarray(values["mechvent"], dtype=np.float64) > 0
    respiration = _score_below(pao2_fio2, (100, 200, 300, 400))
    respiration = np.where(ventilated, respiration, np.minimum(respiration, 2))
    coagulation = _score_below(np.asarray(values["Platelets_count"], dtype=np.float64), (20, 50, 100, 150))
    liver = _score_at_least(np.asarray(values["Total_bili"], dtype=np.float64), (1.2, 2.0, 6.0, 12.0))
    vaso = np.asarray(values["vaso_dose"], dtype=np.float64)
    mean_bp = np.asarray(values["MeanBP"], dtype=np.float64)
    cardiovascular = np.select([vaso > 0.1, vaso > 0, mean_bp < 70], [4, 3, 1], default=0)
    nervous = _score_below(np.asarray(values["GCS"], dtype=np.float64), (6, 10, 13, 15))
    creatinine = _score_at_least(np.asarray(values["Creatinine"], dtype=np.float64), (1.2, 2.0, 3.5, 5.0))
    urine_per_day = np.asarray(values["urine_output"], dtype=np.float64) * 6
    urine = np.select([urine_per_day < 200, urine_per_day < 500], [4, 3], default=0)  # NaN compares False
    renal = np.maximum(creatinine, urine)
    return {
        "respiration": respiration.astype(np.int64),
        "coagulation": coagulation.astype(np.int64),
        "liver": liver.astype(np.int64),
        "cardiovascular": cardiovascular.astype(np.int64),
        "nervous": nervous.astype(np.int64),
        "renal": renal.astype(np.int64),
    }


def sofa_score(values: Mapping[str, np.ndarray]) -> np.ndarray:
    """Total SOFA (0-24, int64) of every step: the sum of the six organ scores."""
    return np.sum(list(sofa_components(values).values()), axis=0).astype(np.int64)
