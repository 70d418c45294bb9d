"""Quality of the fitted preference model, old fit-reward defaults against new, on the synthetic
cohort and on the same cohort resampled to more deaths: val macro-F1, log-loss,
ROC AUC of P(good) and Brier score beside the majority baseline's, per seed.

    .venv/bin/python benchmarks/reward_quality.py        # about 5 CPU minutes (18 fits)
    .venv/bin/python benchmarks/reward_quality.py --seeds 0 --steps 500 --patients 800   # a quick look

Old defaults: inverse class weights in the loss and stays drawn by w(y) (the paper's Algorithm 1)
and the weights kept at the best class-weighted val loss; new: the defaults of FitRewardConfig; and
the other way to favour the minority once, uniform draws with the loss weighted by w(y). Writes
reports/reward_quality.md, whose first line is the command that made it.
"""

from __future__ import annotations

import argparse
import os
import shlex
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from machine import load_note

from pipelines.run.artifacts import SPLITS, RunFolder, write_parquet, write_text
from pipelines.stages.config import FitRewardConfig, PreprocessConfig
from pipelines.stages.fit_reward import run_fit_reward
from pipelines.stages.preprocess import run_preprocess
from sepsis_rl.data.table import read_trajectories
from sepsis_rl.markdown import markdown_table, number

REPORT = Path("reports/reward_quality.md")
VARIANTS = {
    "old defaults": {"loss_weights": "class", "selection_metric": "weighted-loss"},
    "new defaults": {},
    "new, but uniform draws and the loss weighted": {"sampling": "uniform", "loss_weights": "class"},
}
COLUMNS = [
    ("val_macro_f1", "macro-F1", "majority_macro_f1"),
    ("val_log_loss", "log-loss", "majority_log_loss"),
    ("val_auc", "AUC of P(good)", None),
    ("val_brier", "Brier", "majority_brier"),
    ("val_accuracy", "accuracy", "majority_accuracy"),
]


def oversample_deaths(frame: pd.DataFrame, death_rate: float, seed: int) -> pd.DataFrame:
    """The trajectory table plus copies of its dead stays, drawn with replacement (seeded) and given
    fresh icustayids after the largest one, until deaths are `death_rate` of the stays."""
    died = frame.groupby("icustayid", sort=False)["died"].first().astype(bool)
    n_extra = round(death_rate * (~died).sum() / (1 - death_rate)) - died.sum()
    if n_extra <= 0:
        raise ValueError(f"death_rate {death_rate}: the table already has {died.mean():.3f} deaths")
    chosen = np.random.default_rng(seed).choice(died.index[died], n_extra)
    rows = frame.groupby("icustayid", sort=False).indices
    copies = frame.iloc[np.concatenate([rows[stay] for stay in chosen])].copy()
    copies["icustayid"] = np.repeat(
        frame["icustayid"].max() + 1 + np.arange(n_extra), [len(rows[stay]) for stay in chosen]
    )
    return pd.concat([frame, copies], ignore_index=True)


def fit(run: RunFolder, seed: int, steps: int, settings: dict) -> dict:
    """metrics.json of one fit, and whether it warned that the majority baseline was not beaten."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = run_fit_reward(
            FitRewardConfig(steps=steps, seed=seed, device="cpu", **settings), run, quiet=True
        )
    summary["warned"] = any("majority baseline" in str(warning.message) for warning in caught)
    return summary


def cohort_line(run: RunFolder) -> str:
    parts = []
    for name in ("train", "val"):
        died = read_trajectories(run.split(name), ["died"]).frame.groupby("icustayid")["died"].first()
        parts.append(f"{name} {len(died)} stays, {died.mean():.1%} deaths")
    return "; ".join(parts)


def cohort_table(results: dict[str, list[dict]]) -> str:
    rows = []
    for label, runs in results.items():
        cells = []
        for key, _, _ in COLUMNS:
            values = [run[key] for run in runs]
            known = [value for value in values if value is not None]
            mean = number(float(np.mean(known)), 3) if known else "n/a"
            cells.append(f"{mean} ({' / '.join(number(value, 3) for value in values)})")
        steps = " / ".join(str(run["best_step"]) for run in runs)
        warned = sum(run["warned"] for run in runs)
        rows.append([label, *cells, steps, f"{warned} of {len(runs)}"])
    first = next(iter(results.values()))[0]  # the baseline depends on the data only
    baselines = [number(first[baseline], 3) if baseline else "0.5 (constant)" for _, _, baseline in COLUMNS]
    rows.append(["majority baseline", *baselines, "", ""])
    return markdown_table(["defaults", *(name for _, name, _ in COLUMNS), "best step", "warned"], rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--patients", type=int, default=2000)
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--death-rate", type=float, default=0.25)
    parser.add_argument("--out", type=Path, default=REPORT, help="the report to write")
    arguments = parser.parse_args()
    seeds = [int(seed) for seed in arguments.seeds.split(",")]
    command = (
        f".venv/bin/python benchmarks/reward_quality.py --patients {arguments.patients} "
        f"--steps {arguments.steps} --seeds {shlex.quote(arguments.seeds)} --death-rate {arguments.death_rate}"
    )
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as root:
        synthetic, resampled = RunFolder(Path(root) / "synthetic"), RunFolder(Path(root) / "resampled")
        run_preprocess(PreprocessConfig(patients=arguments.patients, seed=0), synthetic, quiet=True)
        for index, name in enumerate(SPLITS):
            write_parquet(
                resampled.split(name),
                oversample_deaths(
                    read_trajectories(synthetic.split(name)).frame, arguments.death_rate, seed=index
                ),
            )
        cohorts = {
            f"Synthetic cohort ({arguments.patients} patients, seed 0)": synthetic,
            f"The same cohort, dead stays oversampled to {arguments.death_rate:.0%} deaths in each split": resampled,
        }
        sections = []
        for title, run in cohorts.items():
            results = {
                label: [fit(run, seed, arguments.steps, settings) for seed in seeds]
                for label, settings in VARIANTS.items()
            }
            sections += [f"## {title}", "", cohort_line(run), "", cohort_table(results), ""]
    minutes = (time.perf_counter() - started) / 60
    lines = [
        f"`{command}`",
        "",
        "# Reward model quality: old and new `fit-reward` defaults",
        "",
        "Val metrics of the trajectory label (eq. 8 on whole stays) from each fit's `metrics.json`, "
        f"{arguments.steps} steps, seeds {arguments.seeds}: the mean, then each seed's value.",
        "",
        "- old defaults: `--class-weights inverse --sampling weighted --loss-weights class "
        "--selection-metric weighted-loss`, the minority label favoured twice (the paper's Algorithm 1 "
        "and eq. 10), the weights kept at the best class-weighted val loss;",
        "- new defaults: `--class-weights inverse --sampling weighted --loss-weights none "
        "--selection-metric log-loss`, favoured once, by the draws;",
        "- the last row favours it once by the loss instead: `--sampling uniform --loss-weights class`.",
        "",
        "The majority baseline predicts the training majority label (accuracy, macro-F1) or the "
        "training label frequencies (log-loss, Brier) for every stay. Lower is better for log-loss and "
        'Brier. "warned": fits that warned they do not beat the majority baseline on log-loss or '
        "macro-F1. Dead stays are copied within their own split, so val never shares a stay with train.",
        "",
        *sections,
        f"Wall time {minutes:.1f} min, CPU time {time.process_time() / 60:.1f} min, on {os.cpu_count()} "
        f"cores; {load_note('at the end')}.",
    ]
    write_text(arguments.out, "\n".join(lines) + "\n")
    print(f"wrote {arguments.out} in {minutes:.1f} min")


if __name__ == "__main__":
    main()
