"""`experiment report DIR`: reports/paper/README.md and its figures from a grid's results table, each
table beside the paper's own numbers, with what we contradict said outright.

Figure 3 (every method: WDR mean +- sd over seeds, estimated and true mortality), Table 1 (noise n),
Table 6 (RRD on the one-step and the accumulated episodic return), Table 7 ((eta1, eta2)), Figure 4
(the greedy actions on the test split: bars and heatmaps) and Figure 7 (along training). What the
paper's grid asks for and the run did not do (fewer seeds, stays or steps; cells left out) is
listed at the top.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipelines.run.artifacts import RunFolder, save_figure, write_text
from pipelines.stages.evaluate import dose_ranges
from pipelines.studies.experiment import ExperimentConfig, GridPlan, grid_cells
from sepsis_rl.data.schema import MAX_STEPS
from sepsis_rl.data.table import read_trajectories
from sepsis_rl.errors import UserInputError
from sepsis_rl.evaluation.plots import action_bar_chart, action_heatmaps
from sepsis_rl.markdown import markdown_table, percent

PAPER_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "paper.toml"
PAPER_SCALE = {"stays": 17_898, "reward steps": 30_000, "policy steps": 70_000, "seeds": 10}
OURS, D3QN_EC = ("d3qn-ec", "preference"), ("d3qn-ec", "hand")
# the paper's numbers given in its text (Figure 3 is a bar chart: only these two are written out)
PAPER_FIGURE3 = {
    OURS: "WDR 13.15 +- 0.68, est. mortality 6.53%",
    D3QN_EC: "WDR 12.35 +- 0.58",
}
PAPER_PHYSICIAN_WDR = 13.15 / 1.345  # "34.5% higher than the physician (data) strategy"
PAPER_METHODS = {
    ("d3qn-ec", "preference"): "Ours (D3QN-EC, preference reward)",
    ("d3qn-ec", "hand"): "D3QN-EC",
    ("d3qn", "hand"): "D3QN-H",
    ("cql", "hand"): "CQL",
    ("tabular-q", "hand"): "TQL",
    ("fqi-rf", "hand"): "FQIRF",
}
NOT_RERUN = (
    "MoE, the PPO model-based policy (the paper shows the original works' numbers), TQL-History, D3QN-A"
)
PAPER_TABLE1 = {0: (13.15, 0.68), 1: (12.87, 0.72), 3: (12.54, 0.91), 5: (11.86, 1.24), 10: (11.58, 1.86)}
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


def write_paper_report(run: RunFolder, out: Path) -> dict[str, Any]:
    """Read DIR/experiment/{results,curves}.parquet and grid.json; write out/README.md and figures."""
    folder = run.root / "experiment"
    results_path = folder / "results.parquet"
    if not results_path.is_file():
        raise UserInputError(
            f"{results_path}: not found; run `sepsis-rl experiment FILE.toml --run {run.root}` first"
        )
    results = pd.read_parquet(results_path)
    curves = pd.read_parquet(folder / "curves.parquet")
    config = ExperimentConfig.model_validate(json.loads((folder / "grid.json").read_text()))
    ok = results[results["status"] == "ok"]
    if ok.empty:
        raise UserInputError(f"{results_path}: no finished cell to report")
    command = f"sepsis-rl experiment report {run.root} --out {out}"
    figures = out / "figures"
    sections = [
        "# The paper's sepsis experiments, rerun\n",
        f"Regenerate: `{command}` (after `sepsis-rl experiment FILE.toml --run {run.root}`).\n",
        _scale(config, results, folder / "stages"),
        _figure3(ok),
        _table1(ok, run),
        _table6(ok, config.fit_reward.n_samples),
        _table7(ok),
        _figure4(ok, run, figures),
        _figure7(curves, figures),
    ]
    path = write_text(out / "README.md", "\n".join(sections))
    return {
        "cells reported": len(ok),
        "failed cells": int((results["status"] != "ok").sum()),
        "report": str(path),
    }


def _scale(config: ExperimentConfig, results: pd.DataFrame, stages: Path) -> str:
    """What this run is against the paper's: its size, and the cells of paper.toml it lacks."""
    ours = {
        "stays": config.preprocess.patients,
        "reward steps": config.fit_reward.steps,
        "policy steps": config.steps,
        "seeds": len(config.seeds),
    }
    lines = [
        "## What was run, and what was cut\n",
        markdown_table(
            ["", "paper (Table 5)", "this run"],
            ([name, f"{PAPER_SCALE[name]:,}", f"{ours[name]:,}"] for name in PAPER_SCALE),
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
        f"of that form in the simulator ({evaluate.ground_truth_patients:,} new patients, the same for every "
        f"cell). Not rerun: {NOT_RERUN}.",
    ]
    paper = ExperimentConfig.model_validate(_read_toml(PAPER_CONFIG))
    wanted = {cell.id: cell for cell in grid_cells(paper)}
    done = set(results.loc[results["status"] == "ok", "cell"])
    missing = [cell for cell_id, cell in wanted.items() if cell_id not in done]
    by_block: dict[str, int] = {}
    for cell in missing:
        for block in cell.blocks:
            by_block[block] = by_block.get(block, 0) + 1
    ok = results[results["status"] == "ok"]
    blocks = dict.fromkeys(block.name for block in paper.blocks)
    seeds = {
        block: ok.loc[ok["blocks"].str.split(",").apply(lambda names: block in names), "seed"].nunique()
        for block in blocks
    }
    lines.append(
        f"\npaper.toml's grid has {len(wanted)} cells ({len(GridPlan(paper, Path('.'), 1).settings)} reward "
        f"settings); {len(wanted) - len(missing)} of them ran here, at the scale above"
        + (
            "; missing per table: " + ", ".join(f"{block} {count}" for block, count in by_block.items())
            if missing
            else ""
        )
        + ". Seeds per table: "
        + ", ".join(f"{block} {count}" for block, count in seeds.items())
        + "."
    )
    differences = _differences(config.model_dump(mode="json"), paper.model_dump(mode="json"))
    if differences:
        lines.append(
            "\nEvery setting of this run that differs from paper.toml's: "
            + "; ".join(
                f"`{key}` {'(default)' if theirs is None else theirs} -> {ours}"
                for key, theirs, ours in differences
            )
            + "."
        )
    lines.append(_cost(results, stages, paper, wanted))
    failed = results[results["status"] != "ok"]
    if len(failed):
        lines.append(
            f"\n{len(failed)} cell(s) failed: "
            + "; ".join(f"`{row.cell}` ({row.error})" for row in failed.itertuples())
        )
    return "\n".join(lines) + "\n"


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


def _cost(results: pd.DataFrame, stages: Path, paper: ExperimentConfig, wanted: dict) -> str:
    """The measured cost of this run, and paper.toml's whole grid at this scale, one worker: each
    reward setting at the mean measured time of one (the stamps' times, which a worker writes one
    after another), each cell at the measured mean of its algorithm."""
    ok = results[results["status"] == "ok"]
    # each setting's time: its recorded one, else the gap after the stamp before it where no cell
    # ended in between (one worker writes them one after another)
    stamps = sorted(
        (path.stat().st_mtime, path) for path in stages.glob("*.json") if path.stem != "preprocess"
    )
    cells = [path.stat().st_mtime for path in (stages.parent / "cells").rglob("*.json")]
    durations = []
    for (before, _), (after, path) in zip(stamps, stamps[1:]):
        recorded = json.loads(path.read_text()).get("wall_seconds")
        if recorded is not None:
            durations.append(recorded)
        elif not any(before < ended < after for ended in cells):
            durations.append(after - before)
    settings = len(durations)
    per_setting = float(np.mean(durations)) if durations else float("nan")
    per_algo = ok.groupby("algo")["wall_seconds"].mean()
    cells_hours = sum(per_algo.get(cell.algo, per_algo.mean()) for cell in wanted.values()) / 3600
    settings_hours = len(GridPlan(paper, Path("."), 1).settings) * per_setting / 3600
    return (
        f"\n**Cost.** {len(ok)} cells took {ok['wall_seconds'].sum() / 3600:.2f} worker-hours "
        f"({3600 / ok['wall_seconds'].mean():.0f} cells per hour on one worker; per cell: "
        + ", ".join(f"{algo} {seconds:.0f} s" for algo, seconds in per_algo.items())
        + f"), reward settings {per_setting / 60:.1f} minutes each ({settings} timed). paper.toml's whole grid at this "
        f"scale: about {cells_hours + settings_hours:.1f} worker-hours ({cells_hours:.1f} h of cells, "
        f"{settings_hours:.1f} h of reward settings); at Table 5's scale, the cost of one cell is in "
        "[reports/benchmarks/experiment.md](../benchmarks/experiment.md)."
    )


def _read_toml(path: Path) -> dict[str, Any]:
    import tomllib

    return tomllib.loads(path.read_text())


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
        & (frame["eta1"] == 0.3)
        & (frame["eta2"] == 0.7)
        & (frame["episodic"] == "terminal")
    )
    return frame[logged | default]


def _summary_cells(group: pd.DataFrame) -> list[str]:
    return [
        str(group["seed"].nunique()),
        _mean_sd(group["wdr"]),
        _mean_sd(group["paper_wdr"]),
        f"{group['ess'].mean():.0f}",
        percent(group["estimated_mortality"].mean()),
        percent(group["true_mortality"].mean()),
    ]


SUMMARY_COLUMNS = ["seeds", "WDR (ours)", "paper WDR", "ESS", "est. mortality", "true mortality"]
CANNOT_TELL = "**cannot tell**: the seeds' ranges overlap, or a side has one seed"


def _seeds_apart(ours: pd.Series, theirs: pd.Series | float) -> int:
    """+1 where every seed of `ours` is above every seed of `theirs` (or above the number), -1 where
    every one is below; 0 where the ranges overlap or touch, or a side has fewer than 2 seeds: a gap
    inside the seed-to-seed spread, or from one seed, carries no direction."""
    ours = ours.dropna()
    if isinstance(theirs, pd.Series):
        theirs = theirs.dropna()
        if len(theirs) < 2:
            return 0
        low, high = theirs.min(), theirs.max()
    else:
        low = high = theirs
    if len(ours) < 2 or not np.isfinite([low, high]).all():
        return 0
    return 1 if ours.min() > high else -1 if ours.max() < low else 0


def _figure3(ok: pd.DataFrame) -> str:
    cells = _default_setting(ok[ok["blocks"].str.contains("figure3")])
    physician = ok.iloc[0]
    lines = [
        "## Figure 3: every method\n",
        "WDR mean +- sd over seeds. The paper gives its numbers in a bar chart; those written in its text are in the last column.\n",
    ]
    table = [
        ["physician", "logged actions", "-", f"{physician['physician_wdr']:.2f} (observed)", "-", "-"]
        + [
            percent(physician["physician_estimated_mortality"]),
            percent(physician["physician_true_mortality"]),
        ]
        + [f"WDR {PAPER_PHYSICIAN_WDR:.2f} (13.15 / 1.345)"]
    ]
    rows = {}
    for (algo, reward), group in cells.groupby(["algo", "reward"], sort=False):
        rows[(algo, reward)] = group
        label = PAPER_METHODS.get((algo, reward), f"{algo} / {reward}")
        table.append(
            [label, f"{algo} / {reward}", *_summary_cells(group), PAPER_FIGURE3.get((algo, reward), "")]
        )
    lines += [
        markdown_table(["method", "algo / reward", *SUMMARY_COLUMNS, "paper"], table, align="ll" + "r" * 6),
        "",
    ]
    lines += _figure3_claims(rows, physician)
    return "\n".join(lines) + "\n"


def _figure3_claims(rows: dict[tuple[str, str], pd.DataFrame], physician: pd.Series) -> list[str]:
    """The paper's claims about Figure 3, each checked against these numbers."""
    claims = ["### The paper's claims, checked\n"]
    if OURS in rows and D3QN_EC in rows:
        ours, theirs = rows[OURS], rows[D3QN_EC]
        for column, label, better in (
            ("wdr", "WDR (ours, outcome reward)", "higher"),
            ("paper_wdr", "the paper's WDR", "higher"),
            ("true_mortality", "true mortality", "lower"),
        ):
            a, b = ours[column].mean(), theirs[column].mean()
            if not (np.isfinite(a) and np.isfinite(b)):
                continue
            direction = _seeds_apart(ours[column], theirs[column]) * (1 if better == "higher" else -1)
            shown = (lambda v: f"{100 * v:.1f}%") if "mortality" in column else (lambda v: f"{v:.2f}")
            claims.append(
                f"- Ours better than D3QN-EC on {label} ({shown(a)} vs {shown(b)}): "
                + {
                    1: "**agrees** with the paper.",
                    -1: "**contradicts** the paper (its WDR: 13.15 vs 12.35).",
                    0: CANNOT_TELL + ".",
                }[direction]
            )
    if OURS in rows:
        ours = rows[OURS]
        wdr, physician_wdr = ours["wdr"].mean(), physician["physician_wdr"]
        claims.append(
            f"- Ours above the physicians on WDR ({wdr:.2f} vs {physician_wdr:.2f}; the paper: 34.5% above): "
            + {1: "**agrees**.", -1: "**contradicts** the paper.", 0: CANNOT_TELL + "."}[
                _seeds_apart(ours["wdr"], physician_wdr)
            ]
        )
        true, physician_true = ours["true_mortality"].mean(), physician["physician_true_mortality"]
        if np.isfinite(true) and np.isfinite(physician_true):
            claims.append(
                f"- Ours lowers mortality below the physicians' in truth ({100 * true:.1f}% vs {100 * physician_true:.1f}%): "
                + {
                    -1: "**agrees** with the paper's direction.",
                    1: "**contradicts** the paper.",
                    0: CANNOT_TELL + ".",
                }[_seeds_apart(ours["true_mortality"], physician_true)]
            )
        best = min(rows, key=lambda key: rows[key]["true_mortality"].mean())
        level = [
            key
            for key in rows
            if key != best and _seeds_apart(rows[key]["true_mortality"], rows[best]["true_mortality"]) != 1
        ]
        names = ", ".join(PAPER_METHODS.get(key, "/".join(key)) for key in [best, *level])
        claims.append(
            f"- The lowest true mortality of the methods: {CANNOT_TELL} ({names} are not apart)."
            if level
            else f"- The lowest true mortality of the methods: {PAPER_METHODS.get(best, '/'.join(best))} "
            + ("(ours, as the paper claims)." if best == OURS else "(**not ours**: the paper claims ours).")
        )
        estimated = ours["estimated_mortality"].mean()
        claims.append(
            f"- Estimated mortality of ours {100 * estimated:.1f}% against its true {100 * true:.1f}% "
            "(the paper reports only the estimate, 6.53%)."
        )
    return claims + [""]


def _table1(ok: pd.DataFrame, run: RunFolder) -> str:
    cells = ok[ok["blocks"].str.contains("table1") & (ok["eta1"] == 0.3) & (ok["episodic"] == "terminal")]
    lines = [
        "## Table 1: noise n on the training stays' episodic return (d3qn-ec, preference reward)\n",
        "The reward model's quality beside each row: its log-loss of the val stays' labels (from their"
        " clean return; the majority label's in brackets), so the policy's change can be read against it.\n",
    ]
    means, table = {}, []
    for noise, group in cells.groupby("noise"):
        means[noise] = group["wdr"].mean()
        paper = PAPER_TABLE1.get(int(noise) if float(noise).is_integer() else noise)
        table.append(
            [f"{noise:g}", _reward_log_loss(run, group["setting"].iloc[0]), *_summary_cells(group)]
            + [f"{paper[0]:.2f} +- {paper[1]:.2f}" if paper else ""]
        )
    lines.append(
        markdown_table(["n", "reward val log-loss", *SUMMARY_COLUMNS, "paper WDR"], table, align="r" * 9)
    )
    if len(means) > 2:
        correlation = pd.Series(list(means.values()), index=list(means)).corr(
            pd.Series(list(means), index=list(means)), method="spearman"
        )
        lines += [
            "",
            f"Spearman correlation of our WDR with n: {correlation:+.2f} (the paper: WDR falls as n grows, -1.00): "
            + (
                "**agrees** in direction."
                if correlation < 0
                else "**contradicts** the paper: our WDR does not fall with the noise."
            ),
        ]
    return "\n".join(lines) + "\n"


def _reward_log_loss(run: RunFolder, setting: str) -> str:
    """The preference model's val log-loss (and the majority label's) of one reward setting."""
    path = run.root / "settings" / setting / "reward" / "preference" / "metrics.json"
    if not path.is_file():
        return "-"
    metrics = json.loads(path.read_text())
    return f"{metrics['val_log_loss']:.3f} ({metrics['majority_log_loss']:.3f})"


def _table6(ok: pd.DataFrame, n_samples: int) -> str:
    cells = ok[ok["blocks"].str.contains("table6") & (ok["noise"] == 0)]
    lines = [
        "## Table 6: RRD on the one-step and the accumulated episodic return (d3qn-ec)\n",
        "The paper's Table 6 is PointMaze's (reward per episode); here the sepsis analogue: R_ep is the "
        "terminal +-15 (one-step) or the clipped sum of eq. 15's rewards (accumulated). Only the direction compares.\n",
    ]
    means, mortality, table = {}, {}, []
    for (reward, episodic), group in cells.groupby(["reward", "episodic"], sort=False):
        means[(reward, episodic)] = group["true_mortality"].mean()
        mortality[(reward, episodic)] = group["true_mortality"]
        table.append([reward, episodic, *_summary_cells(group), PAPER_TABLE6.get((reward, episodic), "")])
    lines.append(
        markdown_table(["reward", "R_ep", *SUMMARY_COLUMNS, "paper (PointMaze)"], table, align="ll" + "r" * 6)
    )
    same = [
        episodic
        for episodic in ("terminal", "hand-sum")
        if {("rrd-unbiased", episodic), ("rrd-biased", episodic)} <= set(means)
        and means[("rrd-unbiased", episodic)] == means[("rrd-biased", episodic)]
    ]
    if same and n_samples >= MAX_STEPS:
        lines.append(
            f"\nrrd-biased and rrd-unbiased give the same policies here: RRD samples K = min({n_samples}, T) steps "
            f"of each stay, and no stay is longer than {MAX_STEPS} steps, so K = T, the unbiased loss's variance "
            "correction s^2 (1 - K/T) / K is 0 and the two losses are one (`[fit_reward] n_samples` below 18 would "
            "separate them). The paper's two PointMaze rows differ because its episodes are longer than K."
        )
    for reward in ("rrd-unbiased", "rrd-biased"):
        if (reward, "terminal") in means and (reward, "hand-sum") in means:
            one, accumulated = means[(reward, "terminal")], means[(reward, "hand-sum")]
            lines.append(
                f"\n{reward}: true mortality {100 * one:.1f}% on the one-step return, {100 * accumulated:.1f}% on the "
                "accumulated one: "
                + {
                    1: "the accumulated return is better, **as in** the paper.",
                    -1: "the accumulated return is **not** better (the paper: it is).",
                    0: CANNOT_TELL + ".",
                }[_seeds_apart(mortality[(reward, "terminal")], mortality[(reward, "hand-sum")])]
            )
    return "\n".join(lines) + "\n"


def _table7(ok: pd.DataFrame) -> str:
    cells = ok[ok["blocks"].str.contains("table7") & (ok["noise"] == 0) & (ok["episodic"] == "terminal")]
    lines = [
        "## Table 7: the label thresholds (eta1, eta2) (d3qn-ec, preference reward)\n",
    ]
    means, wdr, table = {}, {}, []
    for (eta1, eta2), group in cells.groupby(["eta1", "eta2"]):
        means[(eta1, eta2)] = group["wdr"].mean()
        wdr[(eta1, eta2)] = group["wdr"]
        paper = PAPER_TABLE7.get((round(eta1, 2), round(eta2, 2)))
        table.append(
            [
                f"({eta1:g}, {eta2:g})",
                *_summary_cells(group),
                f"{paper[0]:.2f} +- {paper[1]:.2f}" if paper else "",
            ]
        )
    lines.append(markdown_table(["(eta1, eta2)", *SUMMARY_COLUMNS, "paper WDR"], table, align="l" + "r" * 7))
    if len(means) > 1 and len(set(means.values())) == 1:
        lines.append(
            "\nEvery (eta1, eta2) gives the same policy: on the terminal +-15 alone R_ep takes two values, which "
            "normalise to 0 and 1, so every death is labelled bad and every survivor good whatever the thresholds "
            "in (0, 1). On this return the labels, and so the reward, cannot depend on (eta1, eta2); the paper's "
            "Table 7 differences cannot come from its labels unless its returns had more than two values."
        )
    elif len(means) > 1:
        best = max(means, key=means.get)
        level = [key for key in means if key != best and _seeds_apart(wdr[best], wdr[key]) != 1]
        shown = ", ".join(f"({eta1:g}, {eta2:g})" for eta1, eta2 in [best, *level])
        lines.append(
            f"\nOur best WDR: {CANNOT_TELL} ({shown} are not apart)."
            if level
            else f"\nOur best WDR at ({best[0]:g}, {best[1]:g}): "
            + (
                "**as in** the paper (0.3, 0.7)."
                if best == (0.3, 0.7)
                else "**not** the paper's best (0.3, 0.7)."
            )
        )
    return "\n".join(lines) + "\n"


def _figure4(ok: pd.DataFrame, run: RunFolder, figures: Path) -> str:
    """The greedy actions of ours and D3QN-EC on the test split beside the physicians' (mean counts over seeds)."""
    test = read_trajectories(run.split("test"))
    counts = {"physician": np.bincount(test.actions(), minlength=25).astype(float)}
    cells = _default_setting(ok)
    for (algo, reward), name in ((D3QN_EC, "D3QN-EC"), (OURS, "ours")):
        group = cells[(cells["algo"] == algo) & (cells["reward"] == reward)]
        if len(group):
            counts[name] = np.mean(np.stack(group["greedy_action_counts"].to_list()), axis=0)
    save_figure(figures / "figure4_actions.png", action_bar_chart(counts))
    heatmaps = action_heatmaps(
        counts,
        *dose_ranges(run),
        counted="test steps (a learner: mean over its seeds)",
        title="The physicians' logged actions and the learners' greedy actions on the test steps",
    )
    save_figure(figures / "figure4_heatmaps.png", heatmaps)
    lines = [
        "## Figure 4: actions on the test split\n",
        "![actions](figures/figure4_actions.png)\n",
        "![heatmaps](figures/figure4_heatmaps.png)\n",
    ]
    shares, table = {}, []
    physician = counts["physician"] / counts["physician"].sum()
    for name, values in counts.items():
        share = values / values.sum()
        grid = share.reshape(5, 5)  # row = IV bin, column = vasopressor bin
        shares[name] = {"none": share[0], "vaso": grid[:, 1:].sum(), "high": grid[:, 3:].sum()}
        table.append(
            [name, *(percent(shares[name][key]) for key in ("none", "vaso", "high"))]
            + [f"{0.5 * np.abs(share - physician).sum():.2f}"]
        )
    header = ["policy", "no treatment (action 0)", "any vasopressor", "high vasopressor (bins 3-4)"]
    lines.append(markdown_table([*header, "TV to the physicians"], table, align="lrrrr"))
    if {"ours", "D3QN-EC"} <= set(shares):
        ours, theirs = shares["ours"], shares["D3QN-EC"]
        distance = {
            name: 0.5 * np.abs(counts[name] / counts[name].sum() - physician).sum()
            for name in ("ours", "D3QN-EC")
        }
        lines += [
            "",
            "- The paper: both learned policies give fewer no-treatment actions than the physicians: "
            + (
                "**agrees**."
                if max(ours["none"], theirs["none"]) < shares["physician"]["none"]
                else "**contradicts** (at least one gives more)."
            ),
            "- The paper: ours is closer to the physicians than D3QN-EC: "
            + ("**agrees**." if distance["ours"] < distance["D3QN-EC"] else "**contradicts**."),
            "- The paper: D3QN-EC recommends high vasopressor doses more than ours: "
            + ("**agrees**." if theirs["high"] > ours["high"] else "**contradicts**."),
        ]
    return "\n".join(lines) + "\n"


def _figure7(curves: pd.DataFrame, figures: Path) -> str:
    if curves.empty:
        return "## Figure 7: along training\n\nNo cell kept its checkpoints (`curves` in the grid).\n"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = (
        curves.groupby(["algo", "reward", "step"])[["paper_wdr", "true_mortality"]]
        .agg(["mean", "std"])
        .reset_index()
    )
    figure, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for (algo, reward), group in table.groupby(["algo", "reward"]):
        label = PAPER_METHODS.get((algo, reward), f"{algo}/{reward}")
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
                [
                    PAPER_METHODS.get((row[0], row[1]), f"{row[0]}/{row[1]}"),
                    f"{int(row[2]):,}",
                    f"{row[3]:.2f}",
                ]
                + [percent(row[5])]
                for row in table.itertuples(index=False)  # algo, reward, step, then (mean, sd) of each
            ),
            align="lrrr",
        ),
    ]
    last = curves[curves["step"] == curves["step"].max()].groupby(["algo", "reward"])["paper_wdr"].mean()
    if OURS in last.index and D3QN_EC in last.index:
        lines.append(
            f"\nAt the last step the paper's WDR of ours is {last[OURS]:.2f} against D3QN-EC's {last[D3QN_EC]:.2f}: "
            + (
                "higher, **as in** the paper's Figure 7."
                if last[OURS] > last[D3QN_EC]
                else "**not** higher (the paper: it is)."
            )
            + " The two are on different reward scales (each policy's own learned reward), which is why the paper's "
            "comparison says little; the true mortality beside it is on one scale."
        )
    return "\n".join(lines) + "\n"
