"""Regenerate reports/paper_preset.md: the measured effect of each learner setting of the paper preset.

    sepsis-rl study paper-preset [--config FILE.toml] [--run DIR] [--out reports]

The policy-quality study's machinery (pipelines/studies/policy_quality.py: one simulated run,
train-policy of 3 seeds, each seed's greedy policy rolled out on the same new patients) runs
d3qn-ec on the preference reward under the product defaults, under each setting of the paper
preset alone (pipelines/stages/presets.py, the one source of the values), and under all of them.
Each row is compared with the product row seed by seed (same seeds, same data, same patients):
the mean difference of true mortality with its 95% interval over the seeds
(`sepsis_rl.evaluation.verdict.paired_difference`, the patients' binomial variance added), and
"paper better" or "paper worse" only where that interval excludes zero, otherwise "inconclusive".
Resumable as the policy-quality study is: an unchanged variant is not trained again.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pydantic

from pipelines.run.artifacts import RunFolder, write_text
from pipelines.stages.presets import PAPER_ALGO_SETTINGS
from pipelines.studies.policy_quality import PolicyQualityConfig, Variant, build_report, reference_results
from pipelines.studies.resumable import commit_data, committed_data, made_by
from pipelines.studies.worlds import world_of
from sepsis_rl.config import StrictConfig
from sepsis_rl.evaluation.verdict import paired_difference
from sepsis_rl.markdown import markdown_table, percent
from sepsis_rl.policy.registry import ALGORITHMS

# settings that act only with another one: measured together
TOGETHER = {"memory_stride": "memory"}


class PaperPresetStudyConfig(StrictConfig):
    algo: str = pydantic.Field("d3qn-ec", description="the learner whose paper settings are measured")
    reward: str = pydantic.Field("preference", description="the reward it learns from")
    patients: int = pydantic.Field(3000, gt=0, description="simulated stays of the run")
    seed: int = pydantic.Field(0, ge=0, description="cohort and split seed")
    reward_steps: int = pydantic.Field(2000, gt=0, description="fit-reward steps")
    seeds: list[int] = pydantic.Field([0, 1, 2], min_length=2, description="paired seeds of every row")
    steps: int = pydantic.Field(5000, gt=0, description="gradient steps of every variant")
    rollout_patients: int = pydantic.Field(2000, gt=0, description="new patients per policy")
    rollout_seed: int = pydantic.Field(1, ge=0, description="which new patients")
    device: str = "cpu"


def paper_knobs(algo: str) -> dict[str, dict[str, Any]]:
    """The paper preset's settings of `algo` that differ from its defaults, by knob (`TOGETHER`
    groups a setting with the one it depends on), and `paper preset` with all of them."""
    defaults = ALGORITHMS[algo].config_class().model_dump()
    differing = {key: value for key, value in PAPER_ALGO_SETTINGS[algo].items() if defaults[key] != value}
    knobs: dict[str, dict[str, Any]] = {}
    for key, value in differing.items():
        knobs.setdefault(TOGETHER.get(key, key), {})[key] = value
    return {**knobs, "paper preset": differing}


def variants(config: PaperPresetStudyConfig) -> dict[str, Variant]:
    """The product row (the algorithm's defaults) and one row per knob, by name."""
    stem = f"{config.algo}-{config.reward}"
    rows = {"product": Variant(name=stem, algo=config.algo, reward=config.reward)}
    for knob, settings in paper_knobs(config.algo).items():
        name = f"{stem}-paper" if knob == "paper preset" else f"{stem}-paper-{knob.replace('_', '-')}"
        described = ", ".join(f"{key} = {value}" for key, value in settings.items())
        rows[knob] = Variant(
            name=name, algo=config.algo, reward=config.reward, knob=described, algo_config=settings
        )
    return rows


def build(
    config: PaperPresetStudyConfig,
    run: RunFolder,
    out: Path,
    command: str,
    quiet: bool = False,
    data_command: str | None = None,
) -> Path:
    """Train and roll out every row not done yet (the policy-quality study's cache), write the
    report and, in OUT/data/, its results table and references (`render_from_data` rebuilds the
    report from them); `data_command` (what made the table) follows `command` in the report."""
    rows = variants(config)
    quality = PolicyQualityConfig(
        patients=config.patients,
        seed=config.seed,
        reward_steps=config.reward_steps,
        algos=[],
        seeds=config.seeds,
        steps=config.steps,
        ablations=list(rows.values()),
        rollout_patients=config.rollout_patients,
        rollout_seed=config.rollout_seed,
        device=config.device,
    )
    build_report(quality, run, out, command, quiet, only="*")  # every row, no policy-quality report
    references = reference_results(quality, run, world_of(run, config.rollout_patients, config.rollout_seed))
    seeds = pd.DataFrame(
        [
            {"knob": knob, "variant": variant.name, "seed": row["seed"], "mortality": row["mortality"]}
            for knob, variant in rows.items()
            for row in json.loads((run.root / "quality" / f"{variant.name}.json").read_text())["results"][
                "seeds"
            ]
        ]
    )
    stored = {
        "config": config.model_dump(mode="json"),
        "references": references,
        "data_command": data_command,
    }
    commit_data(out, SEEDS_TABLE, seeds, CONTEXT_FILE, stored)
    return _write(config, seeds, references, out, command, data_command)


SEEDS_TABLE, CONTEXT_FILE = "paper_preset_seeds.csv", "paper_preset_context.json"


def render_from_data(out: Path, command: str) -> Path:
    """The report again from OUT/data/ alone (what `build` committed there)."""
    table_path, stored = committed_data(out, SEEDS_TABLE, CONTEXT_FILE)
    config = PaperPresetStudyConfig.model_validate(stored["config"])
    return _write(config, pd.read_csv(table_path), stored["references"], out, command, stored["data_command"])


def _write(
    config: PaperPresetStudyConfig,
    seeds: pd.DataFrame,
    references: dict[str, dict],
    out: Path,
    command: str,
    data_command: str | None,
) -> Path:
    rows = variants(config)
    mortality = {knob: group.set_index("seed")["mortality"] for knob, group in seeds.groupby("knob")}
    report = render(config, rows, mortality, references, command, data_command)
    return write_text(out / "paper_preset.md", report)


def render(
    config: PaperPresetStudyConfig,
    rows: dict[str, Variant],
    mortality: dict[str, pd.Series],
    references: dict[str, dict],
    command: str,
    data_command: str | None = None,
) -> str:
    product = mortality["product"].loc[config.seeds].to_numpy()
    # the product row first, the reference every other row's difference is taken against
    table = [["product", "the defaults", _mortality_cell(product), "", ""]]
    for knob, variant in rows.items():
        if knob == "product":
            continue
        paper = mortality[knob].loc[config.seeds].to_numpy()
        difference = paired_difference(paper, product, patients=config.rollout_patients)
        verdict = (
            "identical"
            if difference.ties
            else {1: "paper worse", -1: "paper better", 0: "inconclusive"}[difference.sign()]
        )
        table.append(
            [
                knob,
                f"`{variant.knob}`",
                _mortality_cell(paper),
                f"{100 * difference.mean:+.1f} [{100 * difference.low:+.1f}, {100 * difference.high:+.1f}]",
                verdict,
            ]
        )
    physician = references["physician"]
    return "\n".join(
        [
            "# The paper preset's learner settings: measured effect\n",
            f"Regenerate: `{command}`\n",
            *(
                [f"{line}\n"]
                if (
                    line := made_by(command, data_command, "Its results table, in [data/](data/), comes from")
                )
                else []
            ),
            f"{config.algo} on the `{config.reward}` reward, one simulated run of {config.patients:,} stays "
            f"(seed {config.seed}; the reward model {config.reward_steps:,} steps, product settings), "
            f"{config.steps:,} gradient steps, seeds {config.seeds}; each seed's greedy policy rolled out on "
            f"the same {config.rollout_patients:,} new patients (seed {config.rollout_seed}). The simulated "
            f"physicians die at {percent(physician['mortality'])} on the same patients.\n",
            "Each row changes the product defaults by the paper preset's setting(s) shown (`paper preset`: "
            "all of them). True mortality: the mean over the seeds, then each seed's. Difference: paper "
            "minus product true mortality in points, the mean over the paired seeds with its 95% interval "
            "(t over the seeds plus the patients' binomial variance, which counts the two rows' patients "
            "as independent although they are the same patients: conservative); 'paper better' / "
            "'paper worse' only where the interval excludes zero, else 'inconclusive'.\n",
            markdown_table(
                ["knob", "paper setting", "true mortality", "paper - product (points)", "verdict"], table
            ),
            "",
        ]
    )


def _mortality_cell(seeds: np.ndarray) -> str:
    """The mean over the seeds, then each seed's value: `18.1% (18.1 / 17.5 / 18.6)`."""
    return f"{percent(float(np.mean(seeds)))} ({' / '.join(f'{100 * value:.1f}' for value in seeds)})"
