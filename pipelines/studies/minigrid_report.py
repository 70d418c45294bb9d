"""Table 8 (appendix E.3): PPO on three MiniGrid tasks from the episodic reward, from RRD's and from
the preference method's rewards, against the paper's numbers -> OUT/minigrid/table8.md.

The runs are `sepsis-rl minigrid` commands (`make table8`), one run folder for all tasks; this
module gathers their curves into a compact results table, OUT/minigrid/data/curves.csv (a row per
task, method, seed and evaluation) with OUT/minigrid/data/runs.csv (each seed's training speed),
and renders the report from those two files alone, so that the committed tables rebuild it.

Table 8 gives the average episodic reward (1 - 0.9 * steps / max_steps on success, 0 on failure)
as mean +- sd at 1.5M-10M steps. Ours is measured at the last evaluation of each seed. Each claim
("ours above PPO", "ours above RRD") is a paired difference over seeds (the same seeds, so the same
environment draws for both methods) with its 95% t interval: "agrees" or "contradicts" only where
the interval excludes zero.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipelines.run.artifacts import save_figure, write_table, write_text
from sepsis_rl.errors import UserInputError
from sepsis_rl.evaluation.verdict import agreement, paired_difference
from sepsis_rl.markdown import markdown_table

REPORT_NAME = "table8.md"
TASKS = {  # our task name -> the paper's
    "redbluedoors": "RedBlueDoors (8x8)",
    "doorkey": "DoorKey (8x8)",
    "crossing": "SimpleCrossing (S11N5)",
}
# Table 8 as printed: mean +- sd of the episodic reward at the env steps it names. Its DoorKey row
# has four numbers for three columns; read as RRD at 1.5M and at 3.5M steps, ours at 1.5M.
PAPER = {
    ("redbluedoors", "ppo"): "0.009 ± 0.005 (5M)",
    ("redbluedoors", "rrd-unbiased"): "0.035 ± 0.012 (5M)",
    ("redbluedoors", "preference"): "0.901 ± 0.011 (5M)",
    ("doorkey", "ppo"): "0.118 ± 0.096 (3.5M)",
    ("doorkey", "rrd-unbiased"): "0.134 ± 0.082 (1.5M), 0.942 ± 0.010 (3.5M)",
    ("doorkey", "preference"): "0.946 ± 0.006 (1.5M)",
    ("crossing", "ppo"): "0.254 ± 0.134 (10M)",
    ("crossing", "rrd-unbiased"): "0.388 ± 0.192 (10M)",
    ("crossing", "preference"): "0.930 ± 0.067 (10M)",
}
METHOD_NAMES = {
    "ppo": "PPO",
    "rrd-unbiased": "RRD (unbiased)",
    "preference": "Ours (preference)",
    "ircr": "IRCR",
}
CLAIMS = (("preference", "ppo"), ("preference", "rrd-unbiased"))  # the paper: the first above the second
CURVES = ["env", "method", "seed", "step", "episodic_reward", "success_rate"]
RUNS = ["env", "method", "seed", "steps_per_second", "wall_seconds"]
MAKE_DATA = "make table8"


def gather(run: Path, data: Path) -> None:
    """Every task's curves and speeds in run/minigrid/ -> data/curves.csv and data/runs.csv."""
    curves, runs = [], []
    for path in sorted((run / "minigrid").glob("*/*/curves.csv")):
        curves.append(pd.read_csv(path))
        speed = pd.read_csv(path.parent / "runs.csv")
        runs.append(speed.assign(env=path.parent.parent.name, method=path.parent.name))
    if not curves:
        raise UserInputError(f"{run}: no minigrid curves (run `{MAKE_DATA}` first)")
    write_table(data / "curves.csv", pd.concat(curves, ignore_index=True)[CURVES])
    write_table(data / "runs.csv", pd.concat(runs, ignore_index=True)[RUNS])


def read_tables(data: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    tables = []
    for name, columns in (("curves.csv", CURVES), ("runs.csv", RUNS)):
        path = data / name
        if not path.is_file():
            raise UserInputError(f"{path}: missing (gather it from a run folder: drop --from-table)")
        table = pd.read_csv(path)
        missing = [column for column in columns if column not in table.columns]
        if missing:
            raise UserInputError(f"{path}: no column {', '.join(missing)}")
        tables.append(table)
    return tables[0], tables[1]


def final_rewards(curves: pd.DataFrame) -> pd.DataFrame:
    """Each (task, method, seed)'s episodic reward and success at its last evaluation, with the
    mean episodic reward over all its evaluations (the area under its curve)."""
    last = curves.loc[curves.groupby(["env", "method", "seed"])["step"].idxmax()]
    area = curves.groupby(["env", "method", "seed"])["episodic_reward"].mean().rename("mean_over_evaluations")
    return last.set_index(["env", "method", "seed"]).join(area).reset_index()


def _mean_sd(values: pd.Series) -> str:
    return f"{values.mean():.3f} ± {values.std(ddof=1) if len(values) > 1 else float('nan'):.3f}"


def _interval(difference) -> str:
    if not np.isfinite(difference.low):
        return f"{difference.mean:+.3f} (1 seed)"
    return f"{difference.mean:+.3f} [{difference.low:+.3f}, {difference.high:+.3f}]"


def render(curves: pd.DataFrame, runs: pd.DataFrame, command: str) -> tuple[str, object]:
    """The report's markdown and its figure, from the two results tables."""
    final = final_rewards(curves)
    tasks = [task for task in TASKS if task in set(final["env"])]
    methods = [method for method in METHOD_NAMES if method in set(final["method"])]
    lines = [
        "# MiniGrid: Table 8 (appendix E.3)",
        "",
        f"`{command}`",
        "",
        f"Rebuilt from the committed results tables in [minigrid/data/](data/) (made by `{MAKE_DATA}`:"
        " one `sepsis-rl minigrid` command per task, five seeds, every method; the commands are in the"
        " Makefile). PPO with rl-starter-files' settings (16 environments x 128 frames) learns from each"
        " method's rewards; the value is the average episodic reward of the evaluation episodes"
        " (1 - 0.9 steps / max steps on success, 0 on failure), at each seed's last evaluation.",
        "",
    ]
    budgets = final.groupby("env")["step"].max()
    lines += [
        "## Table 8 beside ours",
        "",
        "The paper's numbers are mean ± sd at the env steps it names; ours are mean ± sd over seeds at"
        " our budget, which is far smaller than the paper's (1.5M-10M steps): read ours as the start of"
        " the paper's curves, not as its end points.",
        "",
    ]
    header = [
        "task",
        "method",
        "paper (its steps)",
        "ours: final",
        "ours: mean over evaluations",
        "final success",
        "seeds",
    ]
    rows = []
    for task in tasks:
        for method in methods:
            own = final[(final["env"] == task) & (final["method"] == method)]
            rows.append(
                [
                    TASKS[task],
                    METHOD_NAMES[method],
                    PAPER.get((task, method), "not in Table 8"),
                    _mean_sd(own["episodic_reward"]),
                    _mean_sd(own["mean_over_evaluations"]),
                    _mean_sd(own["success_rate"]),
                    f"{own['seed'].nunique()} at {int(own['step'].max()):,} steps",
                ]
            )
    lines += [markdown_table(header, rows), ""]
    lines += [
        "## The paper's claims, paired over seeds",
        "",
        "The difference of the final episodic reward (and of its mean over evaluations) between two"
        ' methods on the same seeds, with its 95% t interval over the seeds; "agrees" or'
        ' "contradicts" only where the interval excludes zero.',
        "",
    ]
    claim_rows = []
    for task in tasks:
        for better, worse in CLAIMS:
            a = final[(final["env"] == task) & (final["method"] == better)].set_index("seed")
            b = final[(final["env"] == task) & (final["method"] == worse)].set_index("seed")
            seeds = sorted(set(a.index) & set(b.index))
            if not seeds:
                continue
            cells = []
            for column in ("episodic_reward", "mean_over_evaluations"):
                difference = paired_difference(
                    a.loc[seeds, column].to_numpy(), b.loc[seeds, column].to_numpy()
                )
                cells += [_interval(difference), agreement(difference, +1)]
            claim_rows.append(
                [TASKS[task], f"{METHOD_NAMES[better]} above {METHOD_NAMES[worse]}", len(seeds), *cells]
            )
    lines += [
        markdown_table(
            [
                "task",
                "claim",
                "seeds",
                "final: difference",
                "verdict",
                "over evaluations: difference",
                "verdict",
            ],
            claim_rows,
        ),
        "",
    ]
    missing = [TASKS[task] for task in TASKS if task not in tasks]
    if missing:
        lines += [f"Not yet run: {', '.join(missing)} (`{MAKE_DATA}` resumes where it stopped).", ""]
    speed = runs.groupby(["env", "method"])["steps_per_second"].mean().unstack("method")
    lines += [
        "## Training speed",
        "",
        "Env steps/s with PPO updates over each whole run (evaluation excluded), mean over seeds; two"
        " runs shared the 2 cores at a time. The side-by-side benchmark is"
        " [benchmarks/minigrid.md](../benchmarks/minigrid.md).",
        "",
        markdown_table(
            ["task", *[METHOD_NAMES[m] for m in methods]],
            [
                [TASKS[task], *[f"{speed.loc[task, m]:.0f}" for m in methods]]
                for task in tasks
                if task in speed.index
            ],
        ),
        "",
        f"Budget per seed: {', '.join(f'{TASKS[t]} {int(budgets[t]):,}' for t in tasks)} env steps.",
        "",
        "![Table 8 curves](figures/table8.png)",
        "",
    ]
    return "\n".join(lines), figure(curves, tasks, methods)


def figure(curves: pd.DataFrame, tasks: list[str], methods: list[str]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 3.6), squeeze=False)
    for axis, task in zip(axes[0], tasks):
        for method in methods:
            frame = curves[(curves["env"] == task) & (curves["method"] == method)]
            if frame.empty:
                continue
            by_step = frame.groupby("step")["episodic_reward"]
            mean, sd = by_step.mean(), by_step.std(ddof=1).fillna(0.0)
            axis.plot(mean.index, mean.to_numpy(), label=METHOD_NAMES[method])
            axis.fill_between(mean.index, (mean - sd).to_numpy(), (mean + sd).to_numpy(), alpha=0.2)
        axis.set_title(TASKS[task])
        axis.set_xlabel("env steps")
        axis.set_ylim(-0.02, 1.0)
    axes[0][0].set_ylabel("episodic reward (mean ± sd over seeds)")
    axes[0][-1].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig


def write_report(run: Path | None, out: Path, command: str) -> Path:
    """Gather run/minigrid/ into out/minigrid/data/ (unless `run` is None: render what is there),
    then write out/minigrid/table8.md and its figure."""
    folder = out / "minigrid"
    if run is not None:
        gather(run, folder / "data")
    curves, runs = read_tables(folder / "data")
    markdown, fig = render(curves, runs, command)
    save_figure(folder / "figures" / "table8.png", fig)
    return write_text(folder / REPORT_NAME, markdown)
