"""Benchmark of `preprocess`: an hourly cohort of the paper's size (17,898 stays x 48-72 hourly
rows, labs sparse) through read, aggregation, fit, transform and write; wall time, rows/s and peak
memory of the preprocess process. Writes reports/benchmarks/preprocess.md.

    .venv/bin/python benchmarks/preprocess.py [--stays 17898]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
from machine import load_note

from sepsis_rl.data.schema import FEATURE_COLUMNS
from sepsis_rl.features.transform import CLIP_BOUNDS
from sepsis_rl.markdown import markdown_table

REPORT = Path("reports/benchmarks/preprocess.md")
# the laboratory values: the schema's block from Potassium to Arterial_lactate, and the derived P/F ratio
LABS = (
    *FEATURE_COLUMNS[FEATURE_COLUMNS.index("Potassium") : FEATURE_COLUMNS.index("Arterial_lactate") + 1],
    "PaO2_FiO2",
)

PREPROCESS = """
import sys, time, resource
from pathlib import Path
from pipelines.run.artifacts import RunFolder
from pipelines.stages.preprocess import run_preprocess
from pipelines.stages.config import PreprocessConfig
start = time.perf_counter()
run_preprocess(PreprocessConfig(input=Path(sys.argv[1])), RunFolder(Path(sys.argv[2])), quiet=True)
print(time.perf_counter() - start, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def make_hourly_cohort(n_stays: int, seed: int = 0) -> pd.DataFrame:
    """Vectorised random cohort in the hourly format; 13% die (the paper's 2,315 / 17,898)."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(48, 73, n_stays)
    stay = np.repeat(np.arange(1, n_stays + 1), lengths)
    hour = np.arange(len(stay)) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    n = len(stay)
    frame = {
        "icustayid": stay,
        "charttime": pd.Timestamp("2130-01-01") + pd.to_timedelta(hour + 100 * (stay % 1000), "h"),
    }
    for column in FEATURE_COLUMNS:
        low, high, _ = CLIP_BOUNDS[column]
        values = rng.lognormal(0, 0.3, n) * (low + high) / 2  # median mid-range, tails clipped
        if column in LABS:
            values[rng.random(n) < 0.8] = np.nan
        frame[column] = values
    for column in ("gender", "re_admission", "mechvent"):
        frame[column] = (rng.random(n) < 0.4).astype(float)
    frame["input_hourly"] = np.where(rng.random(n) < 0.5, rng.uniform(10, 300, n), 0.0)
    frame["max_dose_vaso"] = np.where(rng.random(n) < 0.2, rng.uniform(0.01, 1.0, n), 0.0)
    frame["output_hourly"] = rng.uniform(0, 150, n)
    died = (rng.random(n_stays) < 2315 / 17898).astype(float)
    frame["died_in_hosp"] = frame["mortality_90d"] = np.repeat(died, lengths)
    return pd.DataFrame(frame)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stays", type=int, default=17898)
    parser.add_argument("--out", type=Path, default=REPORT, help="the report to write")
    arguments = parser.parse_args()
    stays = arguments.stays
    with tempfile.TemporaryDirectory() as folder:
        cohort_path = Path(folder) / "cohort.parquet"
        cohort = make_hourly_cohort(stays)
        rows = len(cohort)
        cohort.to_parquet(cohort_path, index=False)
        del cohort
        started = time.perf_counter()
        result = subprocess.run(
            [sys.executable, "-c", PREPROCESS, str(cohort_path), str(Path(folder) / "run")],
            capture_output=True,
            text=True,
        )
        process_seconds = time.perf_counter() - started
    if result.returncode != 0:
        sys.exit(f"preprocess failed:\n{result.stderr}")
    preprocess_seconds, peak_kib = (float(value) for value in result.stdout.split())
    table = [
        ("stays", f"{stays:,}"),
        ("hourly rows", f"{rows:,}"),
        ("run_preprocess wall time (s)", f"{preprocess_seconds:.1f}"),
        ("process wall time incl. imports (s)", f"{process_seconds:.1f}"),
        ("hourly rows / s", f"{rows / preprocess_seconds:,.0f}"),
        ("peak memory, max RSS (GB)", f"{peak_kib / 2**20:.2f}"),
    ]
    text = "\n".join(
        [
            "# Benchmark: preprocess",
            "",
            "Command: `.venv/bin/python benchmarks/preprocess.py`"
            + (f" --stays {stays}" if stays != 17898 else ""),
            "",
            markdown_table(["measure", "value"], table),
            "",
            f"Measured on {os.cpu_count()} cores, {load_note('at the end')}.",
            "Input: a random hourly parquet (48-72 rows per stay, labs 80% missing).",
            "",
        ]
    )
    print(text)
    arguments.out.parent.mkdir(parents=True, exist_ok=True)
    arguments.out.write_text(text)


if __name__ == "__main__":
    main()
