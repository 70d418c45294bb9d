"""`experiment report SOURCE`: reports/paper/README.md and its figures from a grid's results, each
table beside the paper's own numbers, each of the paper's claims judged on paired seeds.

SOURCE is a grid's run folder (its DIR/experiment/), or a folder holding the results it wrote
(results.parquet, one row per cell and seed; curves.parquet, grid.json and cohort.json beside
it), or that results.parquet itself. The report copies those files to OUT/data/ and reads only
them, so `sepsis-rl experiment report OUT/data --out OUT` (the command at the report's top)
rebuilds it from what is committed. Several SOURCEs merge: runs under different presets, and the
committed results beside a later sitting's run folders (which hold only that sitting's cells).

Figure 3 (the paper's rows by its names, each mapped to an algorithm, reward and preset of ours),
Table 1 (noise n), Table 6 (RRD on the one-step and the accumulated episodic return), Table 7
((eta1, eta2)), Tables 1 and 7 on both episodic returns, Figure 4 (greedy actions on the test
split), Figure 6 (the test stays' mortality per return bin, the `bins` map) and Figure 7 (along
training). What paper.toml asks for and the run did not do (fewer
seeds, stays or steps; cells left out) is listed at the top.

A claim compares two rows on their shared seeds (same seeds, same data): the mean difference with a
t interval over the seeds, widened for a true mortality by the simulated patients' binomial
variance (sepsis_rl/evaluation/verdict.py); "agrees" or "contradicts" only where the interval
excludes zero, a "tie" where the rows are equal on every seed, no verdict from one seed. Where the
paper's text compares means alone (Figure 3's "34.5% higher", Table 7's best thresholds), we do
not: a best is named only where it is apart from every other row.
"""

from __future__ import annotations

import json
import shutil
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipelines.run.artifacts import save_figure, write_json, write_parquet, write_text
from pipelines.stages.presets import PRESETS
from pipelines.studies.experiment import ExperimentConfig, GridPlan, grid_cells
from sepsis_rl.data.schema import MAX_STEPS
from sepsis_rl.errors import UserInputError
from sepsis_rl.evaluation.estimators import GAMMA
from sepsis_rl.evaluation.mortality import MortalityCurve
from sepsis_rl.evaluation.plots import action_bar_chart, action_heatmaps, mortality_curve_plot
from sepsis_rl.evaluation.verdict import PairedDifference, agreement, paired_difference
from sepsis_rl.files import atomic_path
from sepsis_rl.markdown import markdown_table, number, percent

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
PAPER_CONFIG = CONFIGS / "paper.toml"
DATA_FILES = ("results.parquet", "curves.parquet", "grid.json", "cohort.json")
PAPER_SCALE = {"stays": 17_898, "reward steps": 30_000, "policy steps": 70_000, "seeds": 10}
OURS, D3QN_EC = ("d3qn-ec", "preference"), ("d3qn-ec", "hand")
# Figure 3's rows by the paper's names: (name, our algorithm, our reward, how it maps)
PAPER_ROWS = (
    ("Ours", "d3qn-ec", "preference", "D3QN-EC learning eq. 11's preference reward"),
    (
        "D3QN-EC",
        "d3qn-ec",
        "hand",
        "D3QN with the episodic-memory term (Liang et al. 2023) on the hand reward",
    ),
    (
        "D3QN-H",
        "d3qn-h",
        "hand",
        "D3QN on the history state (the last steps' states and actions beside the current state, as "
        "Raghu's model-based code builds it); the paper does not define the name",
    ),
    ("D3QN-A", "d3qn-a", "hand", "D3QN on a sparse autoencoder's code of the state (Raghu's code)"),
    ("CQL", "cql", "hand", "conservative Q-learning (Kaushik et al. 2022)"),
    (
        "Model-based",
        "mb-ppo",
        "hand",
        "PPO in a learned model of the patients (Raghu et al. 2018b); the paper shows the original work's number",
    ),
    (
        "MoE",
        "moe",
        "hand",
        "a gate between a KNN expert and D3QN (Peng et al. 2018); the paper shows the original work's number",
    ),
    ("TQL", "tabular-q", "hand", "value iteration on k-means clusters of the state (Tang et al. 2020)"),
    ("TQL-History", "tql-history", "hand", "tabular Q-learning on (cluster, previous action)"),
    ("FQIRF", "fqi-rf", "hand", "fitted Q iteration with random forests (Raghu et al. 2018a)"),
)
PAPER_NAMES = {(algo, reward): name for name, algo, reward, _ in PAPER_ROWS}
# the paper's numbers given in its text (Figure 3 is a bar chart: only these two are written out)
PAPER_FIGURE3 = {OURS: "WDR 13.15 +- 0.68, est. mortality 6.53%", D3QN_EC: "WDR 12.35 +- 0.58"}
PAPER_PHYSICIAN_WDR = 13.15 / 1.345  # "34.5% higher than the physician (data) strategy"
PAPER_TABLE1 = {0: (13.15, 0.68), 1: (12.87, 0.72), 3: (12.54, 0.91), 5: (11.86, 1.24), 10: (11.58, 1.86)}
DEFAULT_ETAS = (0.3, 0.7)
PAPER_TABLE7 = {
    (0.4, 0.6): (12.72, 0.41),
    (0.33, 0.66): (12.81, 0.62),
    (0.3, 0.7): (13.15, 0.68),
    (0.2, 0.8): (12.22, 0.79),
    (0.1, 0.9): (12.08, 0.61),
}
# Table 6 is PointMaze's (reward per episode): the direction is what compares
PAPER_TABLE6 = {
    ("rrd-unbiased", "terminal"): "-1.81 +- 0.13",
    ("rrd-biased", "terminal"): "-1.88 +- 0.17",
    ("rrd-unbiased", "hand-sum"): "-0.56 +- 0.11",
    ("rrd-biased", "hand-sum"): "-0.64 +- 0.16",
}
REQUIRED_COLUMNS = (
    "cell",
    "blocks",
    "setting",
    "episodic",
    "noise",
    "eta1",
    "eta2",
    "algo",
    "reward",
    "seed",
    "status",
    "policy_form",
    "wdr",
    "ess",
    "paper_wdr",
    "estimated_mortality",
    "true_mortality",
    "physician_wdr",
    "physician_estimated_mortality",
    "physician_true_mortality",
    "wall_seconds",
    "labels_changed",
    "label_stays",
    "reward_val_log_loss",
    "reward_majority_log_loss",
    "greedy_action_counts",
)
NOT_RUN = "None of this table's cells has run yet."
GREEDY_TRUTH = "greedy_true_mortality"  # the deployed policy's, where the grid records it
KNN_TRUTH = "physician_model_true_mortality"  # the KNN physician model in closed loop, where recorded


def results_folder(source: Path) -> Path:
    """The folder of the results SOURCE names: DIR/experiment/ of a run folder, the folder of a
    results.parquet, or a folder holding one."""
    if source.suffix == ".parquet":
        folder = source.parent
    elif (source / "experiment" / "results.parquet").is_file():
        folder = source / "experiment"
    else:
        folder = source
    for name in ("results.parquet", "grid.json"):
        if not (folder / name).is_file():
            raise UserInputError(
                f"{source}: no {name} in {folder}; give a grid's run folder (after "
                "`sepsis-rl experiment FILE.toml --run DIR`) or a folder of its results (e.g. reports/paper/data)"
            )
    return folder


class ReportData:
    """What the report reads: the results rows, the curves, the grid's config and the test split's
    logged actions and dose bins (cohort.json; Figure 4 is left out without it)."""

    def __init__(self, folder: Path) -> None:
        self.results = pd.read_parquet(folder / "results.parquet")
        missing = [column for column in REQUIRED_COLUMNS if column not in self.results]
        if missing:
            raise UserInputError(
                f"{folder / 'results.parquet'}: no column {', '.join(missing)}; rerun the grid "
                "(`sepsis-rl experiment FILE.toml`) to rewrite its results table"
            )
        curves = folder / "curves.parquet"
        self.curves = pd.read_parquet(curves) if curves.is_file() else pd.DataFrame()
        try:
            self.config = ExperimentConfig.model_validate(json.loads((folder / "grid.json").read_text()))
        except ValueError as error:
            raise UserInputError(
                f"{folder / 'grid.json'}: not a grid's config ({str(error).splitlines()[0]})"
            )
        cohort = folder / "cohort.json"
        self.cohort = json.loads(cohort.read_text()) if cohort.is_file() else None
        self.ok = self.results[self.results["status"] == "ok"].copy()
        if self.ok.empty:
            raise UserInputError(f"{folder / 'results.parquet'}: no finished cell to report")
        if "preset" not in self.ok:
            self.ok["preset"] = "product"
        if not self.curves.empty and "preset" not in self.curves:
            self.curves["preset"] = "product"
        self.patients = int(self.config.evaluate.ground_truth_patients)
        greedy = GREEDY_TRUTH in self.ok and self.ok[GREEDY_TRUTH].notna().any()
        self.truth = GREEDY_TRUTH if greedy else "true_mortality"
        form = "greedy" if greedy else str(self.ok["policy_form"].iloc[0])
        self.truth_form = f"the **{form}** policy" if greedy else f"the **{form}** form of the policy"


def write_paper_report(source: Path | list[Path], out: Path) -> dict[str, Any]:
    """Copy the results of SOURCE (one, or the runs of one grid under several presets) to out/data/
    and write out/README.md and out/figures/ from that copy."""
    folders = [results_folder(path) for path in ([source] if isinstance(source, Path) else source)]
    data = out / "data"
    if len(folders) > 1:
        _merge_results(folders, data)
    elif folders[0].resolve() != data.resolve():
        for name in DATA_FILES:
            if (folders[0] / name).is_file():
                with atomic_path(data / name) as temporary:
                    shutil.copyfile(folders[0] / name, temporary)
    report = ReportData(data)
    ok, figures = report.ok, out / "figures"
    sections = [
        "# The paper's sepsis experiments, rerun\n",
        f"Regenerate: `sepsis-rl experiment report {data} --out {out}` (from the results table committed "
        f"in [data/](data/); `make paper` reruns the grid, resuming, and then this).\n",
        _scale(report),
        _verdicts(report),
        _figure3(report),
        _table1(report),
        _table6(report),
        _table7(report),
        _figure4(report, figures),
        _figure6(report, figures),
        _figure7(report, figures),
    ]
    path = write_text(out / "README.md", "\n".join(sections))
    return {
        "cells reported": len(ok),
        "failed cells": int((report.results["status"] != "ok").sum()),
        "report": str(path),
        "data": str(data),
    }


def _merge_results(folders: list[Path], data: Path) -> None:
    """One results table (and curves) in `data` from several sources of the same grid on the same
    data: runs under different presets, and the results committed before (e.g. reports/paper/data)
    beside the runs of a later sitting, which need not hold the cells that table has. A cell (of a
    preset) that several sources hold is the last one's, curves and all; the first source's
    grid.json and cohort.json stand for all."""
    grids = [json.loads((folder / "grid.json").read_text()) for folder in folders]
    cohorts = [_read_json(folder / "cohort.json") for folder in folders]
    for folder, grid, cohort in zip(folders[1:], grids[1:], cohorts[1:]):
        if grid["preprocess"] != grids[0]["preprocess"]:
            raise UserInputError(
                f"{folder / 'grid.json'}: its preprocess differs from {folders[0] / 'grid.json'}'s; the presets "
                "must be compared on the same data"
            )
        if (
            cohort is not None
            and cohorts[0] is not None
            and cohort["physician_action_counts"] != cohorts[0]["physician_action_counts"]
        ):
            raise UserInputError(
                f"{folder / 'cohort.json'}: its test split's logged actions differ from {folders[0] / 'cohort.json'}'s; "
                "the results are not of the same data"
            )
    tables = {}
    for name in ("results.parquet", "curves.parquet"):
        frames = []
        for source, (folder, grid) in enumerate(zip(folders, grids)):
            if (folder / name).is_file():
                frame = pd.read_parquet(folder / name)
                if "preset" not in frame:  # a run's table names its preset; older ones its grid.json
                    frame["preset"] = grid.get("preset", "product")
                frames.append(frame.assign(source=source))
        tables[name] = pd.concat(frames, ignore_index=True) if frames else None
    results = tables["results.parquet"]
    # a finished row wins over a failed one (a later sitting's failure does not undo a result)
    results = results.assign(finished=results["status"] == "ok").sort_values(
        ["finished", "source"], kind="stable"
    )
    results = results.drop_duplicates(["preset", "cell"], keep="last").sort_index().drop(columns="finished")
    kept = pd.MultiIndex.from_frame(results[["preset", "cell", "source"]])
    write_parquet(data / "results.parquet", results.drop(columns="source").reset_index(drop=True))
    curves = tables["curves.parquet"]
    if curves is not None:
        curves = curves[pd.MultiIndex.from_frame(curves[["preset", "cell", "source"]]).isin(kept)]
        write_parquet(data / "curves.parquet", curves.drop(columns="source").reset_index(drop=True))
    for name, content in (("grid.json", grids[0]), ("cohort.json", cohorts[0])):
        if content is not None:
            write_json(data / name, content)


def _read_json(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None


# ---- the scale ----------------------------------------------------------------------------------
def _grid_file(config: ExperimentConfig) -> str | None:
    """The grid file of pipelines/configs/ whose settings are the run's, if one is."""
    for path in sorted(CONFIGS.glob("paper*.toml")):
        try:
            if ExperimentConfig.model_validate(_read_toml(path)) == config:
                return f"pipelines/configs/{path.name}"
        except ValueError:
            continue
    return None


def _scale(report: ReportData) -> str:
    """What this run is against the paper's: its size, and the cells of paper.toml it lacks."""
    config, ok, results = report.config, report.ok, report.results
    groups = ok.groupby(["setting", "algo", "reward"])["seed"].nunique()
    ours = {
        "stays": f"{config.preprocess.patients:,}",
        "reward steps": f"{config.fit_reward.steps:,}",
        "policy steps": f"{config.steps:,}",
        "seeds": f"{groups.min()}" if groups.min() == groups.max() else f"{groups.min()}-{groups.max()}",
    }
    grid_file = _grid_file(config)
    origin = (
        f"`sepsis-rl experiment {grid_file}` (`make paper PAPER_GRID={grid_file}`)"
        if grid_file
        else "a grid of its own (its settings in data/grid.json)"
    )
    lines = [
        "## What was run, and what was cut\n",
        f"The results are those of {origin}, at this scale:\n",
        markdown_table(
            ["", "paper (Table 5)", "this run"],
            ([name, f"{PAPER_SCALE[name]:,}", ours[name]] for name in PAPER_SCALE),
            align="lrr",
        ),
    ]
    evaluate = config.evaluate
    lines += [
        "",
        f"Each cell: train-policy for one seed, then evaluate on the test split: WDR of the "
        f"**{evaluate.policy_form}** form on the real outcome reward (`reward_{evaluate.eval_reward}`, "
        f"{evaluate.q_model.upper()} as its Q-model), the paper's own WDR (`paper WDR`: the policy's Q and "
        "softmax(Q) on the reward it learned from, as the paper's code computes it), the estimated mortality "
        f"(the value through the `{evaluate.mortality_map}` return -> mortality map) and the true mortality "
        f"of {report.truth_form} in the simulator ({report.patients:,} new patients, the same for every cell).",
    ]
    if "paper" in set(report.ok["preset"]) and report.config.preset != "paper":
        paper_evaluate = PRESETS["paper"]["evaluate"]
        lines.append(
            "\nThat is the product preset's evaluation (data/grid.json). The `paper` rows take every stage's "
            "values from the paper preset instead ([docs/paper_preset.md](../../docs/paper_preset.md)): WDR of "
            f"the **{paper_evaluate['policy_form']}** form (eq. 14), the `{paper_evaluate['mortality_map']}` "
            f"map, the KNN physician at k = {paper_evaluate['behaviour']['n_neighbors']}, each stay's WDR "
            "clipped, and their reward models and learners as the authors' code has them; their true mortality "
            "is of the greedy policy too."
        )
    paper = ExperimentConfig.model_validate(_read_toml(PAPER_CONFIG))
    wanted = {cell.id: cell for cell in grid_cells(paper)}
    missing = _missing_cells(ok, wanted)
    ran_per_preset = []
    for preset in PRESETS:  # the paper's grid is wanted under each preset
        by_block: dict[str, int] = {}
        for cell in missing[preset]:
            for block in cell.blocks:
                by_block[block] = by_block.get(block, 0) + 1
        ran_per_preset.append(
            f"{preset} {len(wanted) - len(missing[preset])}"
            + (
                " (missing per table: " + ", ".join(f"{b} {n}" for b, n in by_block.items()) + ")"
                if by_block
                else ""
            )
        )
    lines.append(
        f"\npaper.toml's grid has {len(wanted)} cells ({len(GridPlan(paper, Path('.'), 1).settings)} reward "
        f"settings), each wanted under both presets; ran here, at the scale above: {'; '.join(ran_per_preset)}"
        + ". Seeds per table: "
        + ", ".join(
            f"{block} {ok.loc[ok['blocks'].str.split(',').apply(lambda names: block in names), 'seed'].nunique()}"
            for block in dict.fromkeys(block.name for block in paper.blocks)
        )
        + ". All of paper.toml's cells at Table 5's scale under both presets: `make paper` (`sepsis-rl experiment "
        "pipelines/configs/paper.toml --run runs/paper`, the same with `--preset paper --run runs/paper-paper`, "
        "then `sepsis-rl experiment report reports/paper/data runs/paper runs/paper-paper --out reports/paper`); "
        "each grid resumes where it stopped, and the report keeps the committed cells a new run folder lacks."
    )
    figure3 = _default_setting(ok[ok["blocks"].str.contains("figure3")])
    not_run = []
    for preset, rows in figure3.groupby("preset"):
        ran = set(zip(rows["algo"], rows["reward"]))
        names = [name for name, algo, reward, _ in PAPER_ROWS if (algo, reward) not in ran]
        not_run.append(f"{preset} {', '.join(names) if names else 'none'}")
    lines.append(
        f"\nPresets run: {', '.join(sorted(ok['preset'].unique()))}. Figure 3's rows not run here: "
        + "; ".join(not_run)
        + "."
    )
    of_paper_grid = grid_file == "pipelines/configs/paper.toml"
    if of_paper_grid:
        lines.append(_still_to_run(missing, wanted))
    differences = _differences(config.model_dump(mode="json"), paper.model_dump(mode="json"))
    if differences:
        lines.append(
            "\nEvery setting of this run that differs from paper.toml's: "
            + "; ".join(
                f"`{key}` {'(default)' if theirs is None else theirs} -> {mine}"
                for key, theirs, mine in differences
            )
            + "."
        )
    lines.append(_cost(report, paper, wanted, missing if of_paper_grid else None))
    failed = results[results["status"] != "ok"]
    if len(failed):
        lines.append(
            f"\n{len(failed)} cell(s) failed: "
            + "; ".join(f"`{row.cell}` ({row.error})" for row in failed.itertuples())
        )
    return "\n".join(lines) + "\n"


def _missing_cells(ok: pd.DataFrame, wanted: dict) -> dict[str, list]:
    """Per preset, paper.toml's cells (of `wanted`, by id) without a finished row in `ok`."""
    missing = {}
    for preset in PRESETS:
        done = set(ok.loc[ok["preset"] == preset, "cell"])
        missing[preset] = [cell for cell_id, cell in wanted.items() if cell_id not in done]
    return missing


def _still_to_run(missing: dict[str, list], wanted: dict) -> str:
    """paper.toml's groups of seeds (reward setting, algorithm, reward) that have not run, per
    preset and table, with their missing seeds, and per preset the command that runs exactly them."""
    seeds_of = Counter(cell.group_id for cell in wanted.values())
    lines = ["\n**Still to run** at this scale (group: seeds missing), by table and preset:\n"]
    commands = []
    for preset, cells in missing.items():
        by_block: dict[str, dict[str, list[int]]] = {}
        for cell in cells:
            block = cell.blocks[0]  # a group shared by several tables is listed under its first
            by_block.setdefault(block, {}).setdefault(cell.group_id, []).append(cell.seed)
        if not by_block:
            lines.append(f"- {preset}: nothing, every cell has run.")
            continue
        globs = []
        for block, groups in by_block.items():
            lines.append(
                f"- {preset}, {block}: "
                + ", ".join(f"`{group}` (seeds {_seed_ranges(seeds)})" for group, seeds in groups.items())
            )
            for group, seeds in groups.items():
                every = len(seeds) == seeds_of[group]
                globs += [f"{group}-s*"] if every else [f"{group}-s{seed}" for seed in seeds]
        flags = "--run runs/paper" if preset == "product" else f"--preset {preset} --run runs/paper-{preset}"
        commands.append(
            f"- {preset}: `sepsis-rl experiment pipelines/configs/paper.toml {flags} "
            f"--only '{','.join(globs)}' --workers 1 --threads 1`"
        )
    if commands:
        lines.append(
            "\nThe commands that run exactly these cells, one core each (the presets' run folders differ, so "
            "the two can run side by side):\n"
        )
        lines += commands
    lines.append(
        "\nThen `sepsis-rl experiment report reports/paper/data runs/paper runs/paper-paper --out reports/paper` "
        "(the committed results first: a cell of a later source replaces its row). A sitting may run some of "
        "them (`--only` takes any of these globs; `make paper PAPER_ONLY='...'` runs both presets one after "
        "the other on two workers) and resume the rest later: an interrupted training goes on from its last "
        "checkpoint in the run folder, and a group cut off in its evaluation is evaluated again without "
        "training again."
    )
    return "\n".join(lines)


def _seed_ranges(seeds: list[int]) -> str:
    """1, 2, 3, 5 -> '1-3, 5'."""
    runs: list[list[int]] = []
    for seed in sorted(seeds):
        if runs and seed == runs[-1][-1] + 1:
            runs[-1].append(seed)
        else:
            runs.append([seed])
    return ", ".join(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]) for run in runs)


def _differences(ours: dict[str, Any], paper: dict[str, Any], prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(key, paper's value, ours) of every setting outside the blocks where the two grids differ."""
    found = []
    for key in sorted(set(ours) | set(paper)):
        if key == "blocks":
            continue
        mine, theirs = ours.get(key), paper.get(key)
        if isinstance(mine, dict) and isinstance(theirs, dict):
            found += _differences(mine, theirs, f"{prefix}{key}.")
        elif mine != theirs:
            found.append((f"{prefix}{key}", theirs, mine))
    return found


def _cost(report: ReportData, paper: ExperimentConfig, wanted: dict, missing: dict[str, list] | None) -> str:
    """The measured cost of this run from the rows' recorded seconds, and what paper.toml's grid
    costs at this scale on one worker, per preset and (`missing`: this run is paper.toml's) still to
    run: each cell at the mean of its algorithm's timed cells, each reward setting at the mean of
    those timed. A cell copied from its twin (`same_as`: the same reward) took no time and times no
    algorithm; an algorithm with no timed cell is named, not guessed."""
    ok = report.ok
    settings = (
        ok.drop_duplicates(["preset", "setting"])["setting_wall_seconds"]
        if "setting_wall_seconds" in ok
        else []
    )
    settings = pd.Series(settings, dtype=float).dropna()
    per_setting = float(settings.mean()) if len(settings) else 0.0
    copied = ok["same_as"].notna() if "same_as" in ok else pd.Series(False, index=ok.index)
    ran, copied_ids = ok[~copied], set(ok.loc[copied, "cell"])
    per_algo = ran.groupby("algo")["wall_seconds"].mean()

    def hours(cells: list) -> float:
        timed = [cell for cell in cells if cell.algo in per_algo and cell.id not in copied_ids]
        return sum(per_algo[cell.algo] for cell in timed) / 3600

    grid_hours = (
        hours(list(wanted.values())) + len(GridPlan(paper, Path("."), 1).settings) * per_setting / 3600
    )
    left = ""
    if missing is not None:
        left_hours = 0.0
        for preset, cells in missing.items():
            fitted = set(ok.loc[ok["preset"] == preset, "setting"])
            to_fit = {cell.setting.id for cell in cells if cell.setting is not None} - fitted
            left_hours += hours(cells) + len(to_fit) * per_setting / 3600
        left = f", and the cells still to run about {left_hours:.1f} worker-hours in all"
    untimed = sorted({cell.algo for cell in wanted.values()} - set(per_algo.index))
    untimed_note = (
        ", "
        + " and ".join(
            f"{algo}'s {sum(cell.algo == algo for cell in wanted.values())} cells per preset"
            for algo in untimed
        )
        + " not counted (none timed yet)"
        if untimed
        else ""
    )
    copies = (
        f" ({int(copied.sum())} more copied from a twin setting with the same reward)" if copied.any() else ""
    )
    presets = sorted(ok["preset"].unique())
    of_presets = "both presets" if len(presets) == 2 else f"the {presets[0]} preset"
    return (
        f"\n**Cost.** {len(ran)} cells of {of_presets} took {ran['wall_seconds'].sum() / 3600:.2f} worker-hours"
        f"{copies} (per cell: "
        + ", ".join(f"{algo} {seconds:.0f} s" for algo, seconds in per_algo.items())
        + "), "
        + (
            f"reward settings {_duration(per_setting)} each ({len(settings)} timed)"
            if len(settings)
            else "no reward setting timed"
        )
        + f". At those costs paper.toml's grid at this scale takes about {grid_hours:.1f} worker-hours per preset"
        f"{left}{untimed_note}; at Table 5's scale, the cost of one cell is in "
        "[reports/benchmarks/experiment.md](../benchmarks/experiment.md)."
    )


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} minutes"


def _read_toml(path: Path) -> dict[str, Any]:
    import tomllib

    return tomllib.loads(path.read_text())


# ---- paired claims ------------------------------------------------------------------------------
def _verdicts(report: ReportData) -> str:
    return (
        "## How the verdicts are made\n\n"
        "Each claim of the paper compares two rows on the seeds they share (same seeds, same data): the mean "
        "over those seeds of the difference, with a 95% Student t interval over the seeds (n - 1 degrees of "
        "freedom). For a true mortality the interval also holds the patients' sampling: every cell is scored "
        f"on the same {report.patients:,} simulated patients, so the seeds share one draw of them, and the "
        "variance adds the binomial variance of the two mortalities (as if their patients were independent, "
        "which over-states it: the interval is conservative). A WDR's interval is over seeds only: every seed "
        "is scored on the same test stays. The verdict is **agrees** or **contradicts** only where the "
        "interval excludes zero, **inconclusive** where it holds it, **tie** where the two rows are equal "
        "on every seed (the same policy), and **inconclusive: 1 seed** where they share one seed. No best is "
        "named among rows that are not apart.\n"
    )


def _paired(a: pd.DataFrame, b: pd.DataFrame, column: str) -> tuple[np.ndarray, np.ndarray]:
    """`column` of a and of b on the seeds both have (and a value), in seed order."""
    merged = (
        a[["seed", column]]
        .merge(b[["seed", column]], on="seed", suffixes=("_a", "_b"))
        .dropna()
        .sort_values("seed")
    )
    return merged[f"{column}_a"].to_numpy(np.float64), merged[f"{column}_b"].to_numpy(np.float64)


def _shown(difference: PairedDifference, points: bool) -> str:
    """The mean difference and its interval, in percentage points for a share or a mortality."""
    scale, digits, unit = (100, 1, " points") if points else (1, 2, "")
    mean = f"{scale * difference.mean + 0.0:+.{digits}f}{unit}"  # + 0.0: no "-0.0" for a zero
    if difference.n_seeds < 2:
        return f"{mean} (1 seed)"
    return (
        f"{mean}, 95% interval [{scale * difference.low:+.{digits}f}, {scale * difference.high:+.{digits}f}] "
        f"({difference.n_seeds} paired seeds)"
    )


def _judged(
    a: np.ndarray, b: np.ndarray | float, claimed: int, patients: int | None, points: bool = False
) -> tuple[str, str]:
    """(difference shown, verdict) of the claim that a - b has the sign `claimed`; a and b are
    mortalities on `patients` simulated patients where that is given, shares where `points`."""
    if np.size(a) == 0:
        return "no shared seed", "not run"
    difference = paired_difference(a, b, patients)
    return _shown(difference, points or patients is not None), agreement(difference, claimed)


def _claim(
    text: str,
    a: np.ndarray,
    b: np.ndarray | float,
    claimed: int,
    patients: int | None = None,
    points: bool = False,
) -> str:
    shown, verdict = _judged(a, b, claimed, patients, points)
    return f"- {text}: {shown}: **{verdict}**."


def _mean_sd(values: pd.Series, digits: int = 2) -> str:
    values = values.dropna()
    if values.empty:
        return "n/a"
    sd = f" +- {values.std(ddof=1):.{digits}f}" if len(values) > 1 else ""
    return f"{values.mean():.{digits}f}{sd}"


def _default_setting(frame: pd.DataFrame) -> pd.DataFrame:
    """The logged-reward cells and the learned-reward ones at n = 0, (0.3, 0.7), terminal R_ep."""
    logged = frame["setting"] == "logged"
    default = (
        (frame["noise"] == 0)
        & (frame["eta1"] == DEFAULT_ETAS[0])
        & (frame["eta2"] == DEFAULT_ETAS[1])
        & (frame["episodic"] == "terminal")
    )
    return frame[logged | default]


def _summary_cells(group: pd.DataFrame, truth: str) -> list[str]:
    return [
        str(group["seed"].nunique()),
        _mean_sd(group["wdr"]),
        _mean_sd(group["paper_wdr"]),
        f"{group['ess'].mean():.0f}",
        percent(group["estimated_mortality"].mean()),
        percent(group[truth].mean()),
    ]


SUMMARY_COLUMNS = ["seeds", "WDR (ours)", "paper WDR", "ESS", "est. mortality", "true mortality"]


def _labels_cell(group: pd.DataFrame) -> str:
    """How many training stays' labels the setting changes against its R_ep's default (and of how many)."""
    changed, stays = group["labels_changed"].iloc[0], group["label_stays"].iloc[0]
    return "n/a" if pd.isna(changed) else f"{int(changed)} of {int(stays)}"


def _reward_log_loss(group: pd.DataFrame) -> str:
    """The preference model's val log-loss (the majority label's in brackets)."""
    loss, majority = group["reward_val_log_loss"].iloc[0], group["reward_majority_log_loss"].iloc[0]
    return "-" if pd.isna(loss) else f"{loss:.3f} ({majority:.3f})"


# ---- Figure 3 -----------------------------------------------------------------------------------
def _figure3(report: ReportData) -> str:
    ok, truth = report.ok, report.truth
    cells = _default_setting(ok[ok["blocks"].str.contains("figure3")])
    lines = [
        "## Figure 3: every method\n",
        "The paper's rows by its names; `ours` says which algorithm (`--algo`), reward (`--reward`) and preset "
        "stand for each. WDR mean +- sd over seeds. The paper gives its numbers in a bar chart; those written "
        "in its text are in the last column.\n",
    ]
    presets = sorted(cells["preset"].unique())
    rows: dict[tuple[str, str, str], pd.DataFrame] = {}
    table = []
    listed = [(name, algo, reward, mapping) for name, algo, reward, mapping in PAPER_ROWS]
    extra = [
        (f"{algo} / {reward} (not a row of Figure 3)", algo, reward, "")
        for algo, reward in cells[["algo", "reward"]].drop_duplicates().itertuples(index=False)
        if (algo, reward) not in PAPER_NAMES
    ]
    for name, algo, reward, mapping in [*listed, *extra]:
        for preset in presets:
            group = cells[(cells["algo"] == algo) & (cells["reward"] == reward) & (cells["preset"] == preset)]
            ours = f"{algo} / {reward} / {preset}"
            if group.empty:
                table.append([name, ours, "not run", *[""] * 5, PAPER_FIGURE3.get((algo, reward), "")])
                continue
            rows[(algo, reward, preset)] = group
            table.append([name, ours, *_summary_cells(group, truth), PAPER_FIGURE3.get((algo, reward), "")])
    for preset in presets:  # each preset evaluates with its own physician model and protocol
        of_preset = ok[ok["preset"] == preset]
        physician = of_preset.iloc[0]
        table.append(
            [
                "Physician",
                f"the simulated physicians (logged actions) / {preset}",
                "-",
                f"{physician['physician_wdr']:.2f} (observed)",
            ]
            + ["-", "-", percent(physician["physician_estimated_mortality"])]
            + [
                percent(physician["physician_true_mortality"]),
                f"WDR {PAPER_PHYSICIAN_WDR:.2f} (13.15 / 1.345)",
            ]
        )
        knn = (
            percent(of_preset[KNN_TRUTH].dropna().iloc[0])
            if KNN_TRUTH in of_preset and of_preset[KNN_TRUTH].notna().any()
            else "not in these results"
        )
        table.append(
            [
                "(our physician model)",
                f"the KNN physician model in closed loop / {preset}",
                *["-"] * 5,
                knn,
                "",
            ]
        )
    lines += [
        markdown_table(["paper's name", "ours", *SUMMARY_COLUMNS, "paper"], table, align="ll" + "r" * 7),
        "",
        "How each maps: "
        + "; ".join(f"**{name}**: {mapping}" for name, _, _, mapping in PAPER_ROWS)
        + ". **Physician**: the simulated physicians of the cohort, the policy behind the logged actions "
        "(their true mortality is theirs in closed loop on the same new patients).\n",
    ]
    for preset in presets:
        lines += _figure3_claims(
            {key[:2]: group for key, group in rows.items() if key[2] == preset}, preset, report
        )
    return "\n".join(lines) + "\n"


def _figure3_claims(rows: dict[tuple[str, str], pd.DataFrame], preset: str, report: ReportData) -> list[str]:
    """The paper's claims about Figure 3, each judged on paired seeds."""
    truth, patients = report.truth, report.patients
    claims = [f"### The paper's claims, checked (preset {preset})\n"]
    if OURS not in rows:
        return [*claims, "Ours did not run: nothing to check.", ""]
    ours = rows[OURS]
    claims += [
        _claim(
            "Ours above the physicians on WDR (the paper: 34.5% above; ours - physicians)",
            ours["wdr"].to_numpy(),
            ours["physician_wdr"].to_numpy(),
            +1,
        ),
        _claim(
            "Ours below the physicians in true mortality (ours - the simulated physicians)",
            ours[truth].to_numpy(),
            ours["physician_true_mortality"].to_numpy(),
            -1,
            patients,
        ),
    ]
    if D3QN_EC in rows:
        claims.append(
            _claim(
                "Ours above D3QN-EC on the paper's WDR (its own Q on its own learned reward: the two are on "
                "different reward scales)",
                *_paired(ours, rows[D3QN_EC], "paper_wdr"),
                +1,
            )
        )
    claims.append(
        f"- Estimated mortality of ours {percent(ours['estimated_mortality'].mean())} against its true "
        f"{percent(ours[truth].mean())} (the paper reports only the estimate, 6.53%).\n"
    )
    claims.append(
        "Ours against each other method (the paper: ours has the highest WDR and the lowest mortality of "
        "all); differences are ours - theirs on shared seeds:\n"
    )
    table, verdicts = [], []
    for key, theirs in rows.items():
        if key == OURS:
            continue
        wdr_shown, wdr_verdict = _judged(*_paired(ours, theirs, "wdr"), +1, None)
        truth_shown, truth_verdict = _judged(*_paired(ours, theirs, truth), -1, patients)
        verdicts.append(truth_verdict)
        name = PAPER_NAMES.get(key, f"{key[0]} / {key[1]}")
        table.append([name, wdr_shown, wdr_verdict, truth_shown, truth_verdict])
    if table:
        claims += [
            markdown_table(
                ["against", "WDR difference", "verdict", "true mortality difference", "verdict"],
                table,
                align="lrlrl",
            ),
            "",
            "Ours has the lowest true mortality of the methods run: **"
            + (
                "agrees"
                if set(verdicts) == {"agrees"}
                else "contradicts"
                if "contradicts" in verdicts
                else "inconclusive"
            )
            + "** (agrees only where it is below every other, apart; a tie or an inconclusive row leaves no best).",
        ]
    return [*claims, ""]


# ---- Tables 1, 6, 7 -----------------------------------------------------------------------------
EPISODIC_ORDER = {"terminal": 0, "hand-sum": 1}  # the paper's R_ep first


def _presets(report: ReportData) -> list[tuple[str, pd.DataFrame]]:
    """Each preset that ran with its rows, in Figure 3's order: the tables show them side by side
    (a row per setting and preset) and judge each preset's claims on its own pairs."""
    return [
        (preset, report.ok[report.ok["preset"] == preset]) for preset in sorted(report.ok["preset"].unique())
    ]


def _sorted_rows(rows: list[tuple[tuple, list[str]]]) -> list[list[str]]:
    """A table's rows by their keys: each setting's presets next to each other."""
    return [row for _, row in sorted(rows, key=lambda keyed: keyed[0])]


def _preset_claims(intro: str, claims: dict[str, list[str]]) -> list[str]:
    """The claims under `intro`, each preset's under its name."""
    lines = []
    for preset, found in claims.items():
        if found:
            lines += ["", f"Preset {preset}:", "", *found]
    return ["", intro, *lines] if lines else []


def _table1(report: ReportData) -> str:
    truth, patients = report.truth, report.patients
    lines = [
        "## Table 1: noise n on the training stays' episodic return (d3qn-ec, preference reward)\n",
        "On both returns: the terminal +-15 (the paper's) and the accumulated one (the clipped sum of eq. 15's "
        "rewards), where noise can move a stay across a threshold. `labels changed`: the training stays whose "
        "label differs from n = 0's; the reward model's val log-loss beside it (the majority label's in brackets).\n",
    ]
    rows, claims, log_losses = [], {}, {}
    for preset, ok in _presets(report):
        cells = ok[
            ok["blocks"].str.contains("table1")
            & (ok["eta1"] == DEFAULT_ETAS[0])
            & (ok["eta2"] == DEFAULT_ETAS[1])
        ]
        found = claims.setdefault(preset, [])
        for episodic, by_return in cells.groupby("episodic", sort=False):
            default = by_return[by_return["noise"] == 0]
            for noise, group in by_return.groupby("noise"):
                log_losses.setdefault(preset, {})[episodic, noise] = group["reward_val_log_loss"].iloc[0]
                # the paper's R_ep is the terminal +-15
                paper = (
                    PAPER_TABLE1.get(int(noise))
                    if episodic == "terminal" and float(noise).is_integer()
                    else None
                )
                rows.append(
                    (
                        (EPISODIC_ORDER.get(episodic, 2), episodic, noise, preset),
                        [
                            preset,
                            episodic,
                            f"{noise:g}",
                            _labels_cell(group),
                            _reward_log_loss(group),
                            *_summary_cells(group, truth),
                            f"{paper[0]:.2f} +- {paper[1]:.2f}" if paper else "",
                        ],
                    )
                )
                if noise == 0 or default.empty:
                    continue
                same = group["labels_changed"].iloc[0] == 0
                label = f"{episodic}, n = {noise:g} against n = 0"
                if same:
                    label += (
                        " (the same labels, so the same reward model; only eq. 11's R_ep factor is noised)"
                    )
                found += [
                    _claim(f"{label}: WDR falls with the noise", *_paired(group, default, "wdr"), -1),
                    _claim(
                        f"{label}: true mortality rises with the noise",
                        *_paired(group, default, truth),
                        +1,
                        patients,
                    ),
                ]
    lines.append(
        markdown_table(
            ["preset", "R_ep", "n", "labels changed", "reward val log-loss", *SUMMARY_COLUMNS, "paper WDR"],
            _sorted_rows(rows),
            align="lll" + "r" * 9,
        )
        if rows
        else NOT_RUN
    )
    lines += _reward_models_compared(log_losses)
    lines += _preset_claims("The paper: WDR falls as n grows (each n against n = 0, paired seeds):", claims)
    return "\n".join(lines) + "\n"


def _reward_models_compared(log_losses: dict[str, dict[tuple, float]]) -> list[str]:
    """The two presets' reward models on the settings both ran: the same stays and labels, fit-reward
    differing only in its class and loss weights, so the val log-loss is the measured effect of those
    two keys (docs/paper_preset.md). Compared as the table shows them (3 decimals)."""
    if set(log_losses) != {"paper", "product"}:
        return []
    paper, product = (pd.Series(log_losses[preset]).round(3) for preset in ("paper", "product"))
    differences = (paper - product).dropna().round(3)  # aligned on (R_ep, n); a setting one lacks drops
    if differences.empty:
        return []
    lower, higher = int((differences < 0).sum()), int((differences > 0).sum())
    equal = len(differences) - lower - higher
    return [
        "",
        "The reward model under the two presets (the same stays and labels; fit-reward differs only in "
        "`class_weights` and `loss_weights`): the paper preset's val log-loss is the lower in "
        f"{lower} of the {len(differences)} settings both ran, the higher in {higher}"
        + (f", equal in {equal}" if equal else "")
        + ". One fit per setting, so no interval; the log-loss is unweighted, which favours the model whose "
        "training weighted the labels less unevenly.",
    ]


def _table6(report: ReportData) -> str:
    truth, patients = report.truth, report.patients
    lines = [
        "## Table 6: RRD on the one-step and the accumulated episodic return (d3qn-ec)\n",
        "The paper's Table 6 is PointMaze's (reward per episode); here the sepsis analogue: R_ep is the "
        "terminal +-15 (one-step) or the clipped sum of eq. 15's rewards (accumulated). Only the direction compares.\n",
    ]
    rows, claims, ties = [], {}, []
    for preset, ok in _presets(report):
        cells = ok[ok["blocks"].str.contains("table6") & (ok["noise"] == 0)]
        groups = {}
        for (reward, episodic), group in cells.groupby(["reward", "episodic"], sort=False):
            groups[(reward, episodic)] = group
            rows.append(
                (
                    (reward, EPISODIC_ORDER.get(episodic, 2), episodic, preset),
                    [
                        preset,
                        reward,
                        episodic,
                        *_summary_cells(group, truth),
                        PAPER_TABLE6.get((reward, episodic), ""),
                    ],
                )
            )
        for episodic in ("terminal", "hand-sum"):
            pair = [groups.get((reward, episodic)) for reward in ("rrd-unbiased", "rrd-biased")]
            if any(group is None for group in pair):
                continue
            a, b = _paired(*pair, truth)
            if len(a) and paired_difference(a, b).ties:
                ties.append(
                    f"\nOn the {episodic} return rrd-biased and rrd-unbiased **tie** ({preset} preset): "
                    "equal on every seed."
                )
        claims[preset] = [
            _claim(
                f"{reward}: the accumulated return gives a lower true mortality than the one-step one (the paper: "
                "it is better; accumulated - one-step)",
                *_paired(groups[(reward, "hand-sum")], groups[(reward, "terminal")], truth),
                -1,
                patients,
            )
            for reward in ("rrd-unbiased", "rrd-biased")
            if (reward, "terminal") in groups and (reward, "hand-sum") in groups
        ]
    lines.append(
        markdown_table(
            ["preset", "reward", "R_ep", *SUMMARY_COLUMNS, "paper (PointMaze)"],
            _sorted_rows(rows),
            align="lll" + "r" * 7,
        )
        if rows
        else NOT_RUN
    )
    lines += ties
    if ties and report.config.fit_reward.n_samples >= MAX_STEPS:
        lines.append(
            f"RRD samples K = min({report.config.fit_reward.n_samples}, T) steps of each stay, and no stay "
            f"is longer than {MAX_STEPS} steps, so K = T, the unbiased loss's variance correction "
            "s^2 (1 - K/T) / K is 0 and the two losses are one (`[fit_reward] n_samples` below 18 would "
            "separate them). The paper's two PointMaze rows differ because its episodes are longer than K."
        )
    lines += _preset_claims("The paper: the accumulated return is better (paired seeds):", claims)
    return "\n".join(lines) + "\n"


def _table7(report: ReportData) -> str:
    truth, patients = report.truth, report.patients
    lines = [
        "## Table 7: the label thresholds (eta1, eta2) (d3qn-ec, preference reward)\n",
        "On both returns, as Table 1. `labels changed`: the training stays whose label differs from "
        "(0.3, 0.7)'s; a setting that changes none is the default's reward model and policy, not a "
        "setting of its own (the grid copies its cells from (0.3, 0.7)'s where the reward is the same, "
        "docs/experiments.md).\n",
    ]
    rows, claims = [], {}
    for preset, ok in _presets(report):
        cells = ok[ok["blocks"].str.contains("table7") & (ok["noise"] == 0)]
        found = claims.setdefault(preset, [])
        for episodic, by_return in cells.groupby("episodic", sort=False):
            default = by_return[
                (by_return["eta1"] == DEFAULT_ETAS[0]) & (by_return["eta2"] == DEFAULT_ETAS[1])
            ]
            identical = []
            for (eta1, eta2), group in by_return.groupby(["eta1", "eta2"]):
                paper = PAPER_TABLE7.get((round(eta1, 2), round(eta2, 2))) if episodic == "terminal" else None
                paper_cell = f"{paper[0]:.2f} +- {paper[1]:.2f}" if paper else ""
                is_default = (eta1, eta2) == DEFAULT_ETAS
                key = (EPISODIC_ORDER.get(episodic, 2), episodic, eta1, eta2, preset)
                setting = [preset, episodic, f"({eta1:g}, {eta2:g})", _labels_cell(group)]
                if not is_default and group["labels_changed"].iloc[0] == 0:
                    identical.append(f"({eta1:g}, {eta2:g})")
                    rows.append((key, [*setting, "identical to (0.3, 0.7)", *[""] * 6, paper_cell]))
                    continue
                rows.append(
                    (key, [*setting, _reward_log_loss(group), *_summary_cells(group, truth), paper_cell])
                )
                if is_default or default.empty:
                    continue
                label = f"{episodic}: (0.3, 0.7) against ({eta1:g}, {eta2:g})"
                found += [
                    _claim(f"{label}, WDR higher at (0.3, 0.7)", *_paired(default, group, "wdr"), +1),
                    _claim(
                        f"{label}, true mortality lower at (0.3, 0.7)",
                        *_paired(default, group, truth),
                        -1,
                        patients,
                    ),
                ]
            if identical:
                found.append(
                    f"- {episodic}: {', '.join(identical)} change no stay's label: the same reward model and "
                    "policy as (0.3, 0.7), so not ranked. (On the terminal +-15, R_ep takes two values, which "
                    "normalise to 0 and 1: every threshold in (0, 1) labels each death bad and each survivor good.)"
                )
    lines.append(
        markdown_table(
            [
                "preset",
                "R_ep",
                "(eta1, eta2)",
                "labels changed",
                "reward val log-loss",
                *SUMMARY_COLUMNS,
                "paper WDR",
            ],
            _sorted_rows(rows),
            align="lll" + "r" * 9,
        )
        if rows
        else NOT_RUN
    )
    lines += _preset_claims(
        "The paper: (0.3, 0.7) is the best setting (against each setting that changes labels, paired seeds):",
        claims,
    )
    return "\n".join(lines) + "\n"


# ---- Figures 4, 6 and 7 --------------------------------------------------------------------------
def _shares(counts: np.ndarray) -> dict[str, np.ndarray]:
    """Per row of `counts` [n, 25]: the share of no treatment, of any and of high vasopressor."""
    share = counts / counts.sum(axis=1, keepdims=True)
    grid = share.reshape(-1, 5, 5)  # row = IV bin, column = vasopressor bin
    return {
        "none": share[:, 0],
        "vaso": grid[:, :, 1:].sum(axis=(1, 2)),
        "high": grid[:, :, 3:].sum(axis=(1, 2)),
    }


def _figure4(report: ReportData, figures: Path) -> str:
    """The greedy actions of ours and D3QN-EC on the test split beside the physicians' (mean counts
    over seeds), under each preset."""
    if report.cohort is None:
        return "## Figure 4: actions on the test split\n\nNo cohort.json beside the results: not drawn.\n"
    physician = np.asarray(report.cohort["physician_action_counts"], dtype=float)
    per_seed = {}  # "<name> (<preset>)" -> (seeds, [seeds, 25] counts)
    for preset, ok in _presets(report):
        cells = _default_setting(ok)
        for key, name in ((D3QN_EC, "D3QN-EC"), (OURS, "Ours")):
            group = cells[(cells["algo"] == key[0]) & (cells["reward"] == key[1])].sort_values("seed")
            if len(group):
                per_seed[f"{name} ({preset})"] = (
                    group["seed"].to_numpy(),
                    np.stack(group["greedy_action_counts"].to_list()).astype(float),
                )
    counts = {"physician": physician, **{name: values.mean(axis=0) for name, (_, values) in per_seed.items()}}
    save_figure(figures / "figure4_actions.png", action_bar_chart(counts))
    heatmaps = action_heatmaps(
        counts,
        report.cohort["iv_fluid_ranges"],
        report.cohort["vasopressor_ranges"],
        counted="test steps (a learner: mean over its seeds)",
        title="The physicians' logged actions and the learners' greedy actions on the test steps",
    )
    save_figure(figures / "figure4_heatmaps.png", heatmaps)
    lines = [
        "## Figure 4: actions on the test split\n",
        "![actions](figures/figure4_actions.png)\n",
        "![heatmaps](figures/figure4_heatmaps.png)\n",
    ]
    physician_share = {key: float(value[0]) for key, value in _shares(physician[None]).items()}
    distance = {
        name: 0.5
        * np.abs(values / values.sum(axis=1, keepdims=True) - physician / physician.sum()).sum(axis=1)
        for name, (_, values) in per_seed.items()
    }
    table = [["physician", *(percent(physician_share[key]) for key in ("none", "vaso", "high")), "0.00"]]
    for name, (_, values) in per_seed.items():
        shares = _shares(values)
        table.append([name, *(percent(shares[key].mean()) for key in ("none", "vaso", "high"))])
        table[-1].append(f"{distance[name].mean():.2f}")
    header = ["policy", "no treatment (action 0)", "any vasopressor", "high vasopressor (bins 3-4)"]
    lines.append(markdown_table([*header, "TV to the physicians"], table, align="lrrrr"))
    claims = {}
    for preset, _ in _presets(report):
        ours_name, theirs_name = f"Ours ({preset})", f"D3QN-EC ({preset})"
        if not {ours_name, theirs_name} <= set(per_seed):
            continue
        (ours_seeds, ours), (theirs_seeds, theirs) = per_seed[ours_name], per_seed[theirs_name]
        shared = np.intersect1d(ours_seeds, theirs_seeds)
        pick = lambda seeds: np.isin(seeds, shared)  # noqa: E731  (the shared seeds' rows)
        ours_share, theirs_share = _shares(ours[pick(ours_seeds)]), _shares(theirs[pick(theirs_seeds)])
        claims[preset] = [
            _claim(
                "Ours gives fewer no-treatment actions than the physicians (the paper: both learners do)",
                ours_share["none"],
                physician_share["none"],
                -1,
                points=True,
            ),
            _claim(
                "D3QN-EC gives fewer no-treatment actions than the physicians",
                theirs_share["none"],
                physician_share["none"],
                -1,
                points=True,
            ),
            _claim(
                "Ours is closer to the physicians than D3QN-EC (total variation, ours - D3QN-EC)",
                distance[ours_name][pick(ours_seeds)],
                distance[theirs_name][pick(theirs_seeds)],
                -1,
                points=True,
            ),
            _claim(
                "D3QN-EC recommends high vasopressor doses more often than ours (D3QN-EC - ours)",
                theirs_share["high"],
                ours_share["high"],
                +1,
                points=True,
            ),
        ]
    lines += _preset_claims(
        "Each on the shared seeds, as shares of the test steps (the physicians' are one number):", claims
    )
    return "\n".join(lines) + "\n"


def _figure6(report: ReportData, figures: Path) -> str:
    """The test stays' real mortality per bin of their discounted return (the curve each cell's
    evaluate fits, stored in cohort.json), read by the `bins` map at each Figure 3 row's mean WDR."""
    lines = ["## Figure 6: the return -> mortality map\n"]
    stored = (report.cohort or {}).get("mortality_curve")
    if stored is None:
        return (
            "\n".join(lines)
            + "\nNo mortality curve in cohort.json (a grid written before it was kept): not drawn.\n"
        )
    curve = MortalityCurve.from_dict(stored)
    figure3 = _default_setting(report.ok[report.ok["blocks"].str.contains("figure3")])
    values = {"Physician (observed)": float(figure3["physician_wdr"].mean())} if len(figure3) else {}
    for preset, rows in figure3.groupby("preset"):
        for key, name in ((OURS, "Ours"), (D3QN_EC, "D3QN-EC")):
            group = rows[(rows["algo"] == key[0]) & (rows["reward"] == key[1])]
            if len(group):
                values[f"{name} ({preset})"] = float(group["wdr"].mean())
    save_figure(
        figures / "figure6_mortality.png", mortality_curve_plot(curve, "bins", curve.estimate, values)
    )
    filled = curve.patients > 0
    lines += [
        f"The test stays' real discounted return (the evaluation reward, gamma {GAMMA:g}) "
        "in 30 bins over [-15, 15], the deaths of each bin; the `bins` map (the paper preset's) reads a value "
        "by linear interpolation between the filled bins' centres. Each Figure 3 row's mean WDR is marked "
        "(the product's estimated mortality in Figure 3 reads the `linear` map instead).\n",
        "![return -> mortality](figures/figure6_mortality.png)\n",
        markdown_table(
            ["return bin", "stays", "deaths", "mortality"],
            (
                [f"[{low:+.0f}, {high:+.0f})", f"{patients:,}", f"{deaths:,}", percent(deaths / patients)]
                for low, high, patients, deaths, kept in zip(
                    curve.bin_edges[:-1], curve.bin_edges[1:], curve.patients, curve.deaths, filled
                )
                if kept
            ),
            align="lrrr",
        ),
    ]
    if values:
        lines += [
            "",
            "Read through the `bins` map: "
            + "; ".join(
                f"{name} {value:.2f} -> {percent(curve.estimate(value))}" for name, value in values.items()
            )
            + ".",
        ]
    if curve.degenerate:
        lines.append(
            "\nEvery filled bin is all deaths or all survivors: on a terminal-only reward the return separates "
            "the outcomes, so the map is a straight line between the two clusters and the estimate is the value "
            "rescaled (a graded curve, as the paper's Figure 6 draws, needs returns that do not separate the outcomes)."
        )
    return "\n".join(lines) + "\n"


def _figure7(report: ReportData, figures: Path) -> str:
    curves = report.curves
    if curves.empty:
        return "## Figure 7: along training\n\nNo cell kept its checkpoints (`curves` in the grid).\n"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = (
        curves.groupby(["preset", "algo", "reward", "step"])[["paper_wdr", "true_mortality"]]
        .agg(["mean", "std"])
        .reset_index()
    )

    def method(preset: str, algo: str, reward: str) -> str:
        return f"{PAPER_NAMES.get((algo, reward), f'{algo}/{reward}')} ({preset})"

    figure, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for (preset, algo, reward), group in table.groupby(["preset", "algo", "reward"]):
        label = method(preset, algo, reward)
        axes[0].plot(group["step"], group[("paper_wdr", "mean")], marker="o", label=label)
        axes[1].plot(group["step"], 100 * group[("true_mortality", "mean")], marker="o", label=label)
    axes[0].set_ylabel("paper WDR (own Q, learned reward), mean of seeds")
    axes[1].set_ylabel("true mortality %, mean of seeds")
    for axis in axes:
        axis.set_xlabel("gradient step")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7)
    figure.tight_layout()
    save_figure(figures / "figure7_training.png", figure)
    lines = [
        "## Figure 7: along training\n",
        "Each checkpoint: the paper's WDR (its own Q and softmax(Q), on the reward it learned from, the "
        "number the paper plots) and the greedy policy's true mortality on new patients; mean over seeds.\n",
        "![along training](figures/figure7_training.png)\n",
        markdown_table(
            ["method", "step", "paper WDR", "true mortality"],
            (
                [method(row[0], row[1], row[2]), f"{int(row[3]):,}", number(row[4]), percent(row[6])]
                for row in table.itertuples(index=False)  # preset, algo, reward, step, (mean, sd) of each
            ),
            align="lrrr",
        ),
    ]
    claims = {}
    for preset, of_preset in curves.groupby("preset"):
        last = of_preset[of_preset["step"] == of_preset["step"].max()]
        ours = last[(last["algo"] == OURS[0]) & (last["reward"] == OURS[1])]
        theirs = last[(last["algo"] == D3QN_EC[0]) & (last["reward"] == D3QN_EC[1])]
        if len(ours) and len(theirs):
            claims[preset] = [
                _claim(
                    "At the last step the paper's WDR of ours is above D3QN-EC's (the paper's Figure 7; the two "
                    "are on different reward scales, each policy's own learned reward, so this says little)",
                    *_paired(ours, theirs, "paper_wdr"),
                    +1,
                ),
                _claim(
                    "At the last step the greedy true mortality of ours is below D3QN-EC's (one scale)",
                    *_paired(ours, theirs, "true_mortality"),
                    -1,
                    int(report.config.curve_patients),
                ),
            ]
    lines += _preset_claims("Ours against D3QN-EC at the last checkpoint (paired seeds):", claims)
    return "\n".join(lines) + "\n"
