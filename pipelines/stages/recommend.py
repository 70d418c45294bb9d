"""Stage `recommend`: a trained policy applied to new patients.

Reads the cohort (`hourly` or `mimictable`), aggregates it to 4-hour steps and applies the run's
fitted transform (DIR/data/transform.json, never refit), then writes per stay and step the policy's
recommended action, its IV-fluid and vasopressor doses (the medians of its bins in the training
data) and the physician's actual bins and doses.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pandas as pd

from pipelines.run.artifacts import RunFolder, record_stage, write_table
from pipelines.run.progress import progress_bar
from pipelines.run.provenance import require_policy_of_run
from pipelines.stages.config import RecommendConfig
from sepsis_rl.actions import bins_of
from sepsis_rl.cohort.readers import read_cohort
from sepsis_rl.errors import UserInputError
from sepsis_rl.features.aggregation import aggregate_to_steps, blocs_to_steps
from sepsis_rl.features.transform import CohortTransform
from sepsis_rl.policy.registry import load_policy
from sepsis_rl.runtime import resolve_device


def run_recommend(config: RecommendConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    if config.out.suffix.lower() not in (".csv", ".parquet"):
        raise UserInputError(
            f"--out {config.out}: unknown suffix {config.out.suffix!r} (use .csv or .parquet)"
        )
    policy = load_policy(config.policy, str(resolve_device(config.device)))
    transform = CohortTransform.from_dict(json.loads(run.require(run.transform, "preprocess").read_text()))
    require_policy_of_run(config.policy, run)  # its actions index this run's dose bins
    with progress_bar("recommend", total=3, quiet=quiet) as progress:
        cohort = read_cohort(config.input, config.format, config.columns)
        steps = aggregate_to_steps(cohort) if config.format == "hourly" else blocs_to_steps(cohort)
        table = transform.transform(steps)
        progress(1)
        actions = policy.greedy_action(table[transform.state_columns].to_numpy(np.float32))
        progress(2)
        iv_bin, vaso_bin = bins_of(actions)
        recommendations = pd.DataFrame(
            {
                "icustayid": table["icustayid"],
                "step": table["step"],
                "recommended_action": actions,
                "recommended_iv_bin": iv_bin,
                "recommended_vaso_bin": vaso_bin,
                "recommended_iv_fluid": transform.iv_bin_median[iv_bin],
                "recommended_vaso_dose": transform.vaso_bin_median[vaso_bin],
                "physician_action": table["action"],
                "physician_iv_bin": table["iv_bin"],
                "physician_vaso_bin": table["vaso_bin"],
                "physician_iv_fluid": table["iv_fluid"],
                "physician_vaso_dose": table["vaso_dose"],
            }
        )
        write_table(config.out, recommendations)
        progress(3)
    record_stage(
        run,
        "recommend",
        config,
        None,
        inputs=[config.input, config.policy / "weights.pt", run.transform],
        outputs=[config.out],
    )
    agree = float(np.mean(recommendations["recommended_action"] == recommendations["physician_action"]))
    return {
        "stays": int(table["icustayid"].nunique()),
        "steps": len(table),
        "same action as the physician": f"{agree:.1%}",
        "written": str(config.out),
    }
