"""The online experiments against the paper: Table 8 (MiniGrid with PPO, appendix E.3) ->
OUT/minigrid/table8.md and Figure 2 (PointMaze with SAC, section 5.1) -> OUT/maze/figure2.md.

The runs are `sepsis-rl minigrid` / `sepsis-rl maze` commands (`make table8`, `make figure2`) into
one run folder; this module gathers their curves into a compact results table,
OUT/<experiment>/data/curves.csv (a row per task, method, seed and evaluation) with
OUT/<experiment>/data/runs.csv (each seed's training speed), and renders the report from those
two files alone, so that the committed tables rebuild it.

Each seed is measured at its last evaluation (episodic reward and success) and by its mean episodic
reward over all evaluations (the area under its curve: learning speed, the paper's "convergence
speed"). Each claim ("A above B") is a paired difference over seeds (the same seeds, so the same
environment draws for both methods) with its 95% t interval: "agrees" or "contradicts" only where
the interval excludes zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pipelines.run.artifacts import save_figure, write_table, write_text
from sepsis_rl.errors import UserInputError
from sepsis_rl.evaluation.verdict import agreement, paired_difference
from sepsis_rl.markdown import markdown_table

CURVES = ["task", "method", "seed", "step", "episodic_reward", "success_rate"]
RUNS = ["task", "method", "seed", "steps_per_second", "wall_seconds"]


@dataclass(frozen=True)
class OnlineExperiment:
    """One of the paper's online experiments: where its runs lie and what the paper claims."""

    name: str  # the report's folder under OUT/ and the run folder's stage folder
    report: str
    title: str
    make_target: str
    tasks: dict[str, str]  # our task name -> the paper's
    methods: dict[str, str]  # our method name -> the paper's
    paper: dict[tuple[str, str], str]  # (task, method) -> the paper's number, as printed
    claims: tuple[tuple[str, str], ...]  # (a, b): the paper says a above b
    learner: str
    ylim: tuple[float, float]
    # MiniGrid's reward is 0 on every failure, so where no method succeeds the claims compare
    # zeros; PointMaze's is minus the final distance, which ranks methods that never arrive too
    untested_without_success: bool

    def curve_files(self, run: Path) -> list[tuple[str, str, Path]]:
        """(task, method, curves.csv) of every method run in `run`."""
        stage = run / self.name
        if self.name == "minigrid":  # DIR/minigrid/<env>/<method>/
            return [(p.parent.parent.name, p.parent.name, p) for p in sorted(stage.glob("*/*/curves.csv"))]
        # DIR/maze/<method>/, the maze a column (one maze per method folder: the last run's)
        return [
            (str(pd.read_csv(p)["maze"].iloc[0]), p.parent.name, p)
            for p in sorted(stage.glob("*/curves.csv"))
        ]


TABLE8 = OnlineExperiment(
    name="minigrid",
    report="table8.md",
    title="MiniGrid: Table 8 (appendix E.3)",
    make_target="make table8",
    tasks={
        "redbluedoors": "RedBlueDoors (8x8)",
        "doorkey": "DoorKey (8x8)",
        "crossing": "SimpleCrossing (S11N5)",
    },
    methods={
        "ppo": "PPO",
        "rrd-unbiased": "RRD (unbiased)",
        "preference": "Ours (preference)",
        "ircr": "IRCR",
    },
    # Table 8 as printed: mean +- sd of the episodic reward at the env steps it names. Its DoorKey
    # row has four numbers for three columns; read as RRD at 1.5M and at 3.5M steps, ours at 1.5M.
    paper={
        ("redbluedoors", "ppo"): "0.009 ± 0.005 (5M)",
        ("redbluedoors", "rrd-unbiased"): "0.035 ± 0.012 (5M)",
        ("redbluedoors", "preference"): "0.901 ± 0.011 (5M)",
        ("doorkey", "ppo"): "0.118 ± 0.096 (3.5M)",
        ("doorkey", "rrd-unbiased"): "0.134 ± 0.082 (1.5M), 0.942 ± 0.010 (3.5M)",
        ("doorkey", "preference"): "0.946 ± 0.006 (1.5M)",
        ("crossing", "ppo"): "0.254 ± 0.134 (10M)",
        ("crossing", "rrd-unbiased"): "0.388 ± 0.192 (10M)",
        ("crossing", "preference"): "0.930 ± 0.067 (10M)",
    },
    claims=(("preference", "ppo"), ("preference", "rrd-unbiased")),
    learner="PPO with rl-starter-files' settings (16 environments x 128 frames) learns from each method's"
    " rewards; the value is the average episodic reward of the evaluation episodes (1 - 0.9 steps / max"
    " steps on success, 0 on failure)",
    ylim=(-0.02, 1.0),
    untested_without_success=True,
)

FIGURE2 = OnlineExperiment(
    name="maze",
    report="figure2.md",
    title="PointMaze: Figure 2 (section 5.1)",
    make_target="make figure2",
    tasks={"medium": "PointMaze (Medium)"},
    methods={
        "preference": "Ours (preference)",
        "sac": "SAC",
        "sac-gamma-return": "SAC with gamma-return",
        "ircr": "IRCR",
        "rrd-biased": "RRD (biased)",
        "rrd-unbiased": "RRD (unbiased)",
    },
    paper={("medium", "preference"): "curves only: above every baseline"},
    # "our method outperforms the baseline methods in terms of both the average accumulated rewards
    # and the convergence speed ... RRD and IRCR ... perform even worse than SAC with gamma-return"
    claims=(
        ("preference", "sac"),
        ("preference", "sac-gamma-return"),
        ("preference", "ircr"),
        ("preference", "rrd-biased"),
        ("preference", "rrd-unbiased"),
        ("sac-gamma-return", "ircr"),
        ("sac-gamma-return", "rrd-biased"),
        ("sac-gamma-return", "rrd-unbiased"),
    ),
    learner="SAC (Table 2) learns from each method's rewards; the value is the average episodic reward of"
    " the deterministic evaluation episodes (+1 on reaching the goal, minus the final distance otherwise)",
    ylim=(-3.6, 1.05),  # the untrained policies end about 3.2 from the goal
    untested_without_success=False,
)

EXPERIMENTS = {experiment.name: experiment for experiment in (TABLE8, FIGURE2)}


def gather(experiment: OnlineExperiment, run: Path, data: Path) -> None:
    """Every task's curves and speeds in `run` -> data/curves.csv and data/runs.csv."""
    curves, runs = [], []
    for task, method, path in experiment.curve_files(run):
        if task not in experiment.tasks or method not in experiment.methods:
            continue
        curve = pd.read_csv(path).assign(task=task, method=method)
        curves.append(curve)
        runs.append(pd.read_csv(path.parent / "runs.csv").assign(task=task, method=method))
    if not curves:
        raise UserInputError(
            f"{run}: no {experiment.name} curves of {experiment.title} (run `{experiment.make_target}`)"
        )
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
    keys = ["task", "method", "seed"]
    last = curves.loc[curves.groupby(keys)["step"].idxmax()]
    area = curves.groupby(keys)["episodic_reward"].mean().rename("mean_over_evaluations")
    return last.set_index(keys).join(area).reset_index()


def _mean_sd(values: pd.Series) -> str:
    return f"{values.mean():.3f} ± {values.std(ddof=1) if len(values) > 1 else float('nan'):.3f}"


def _interval(difference) -> str:
    if not np.isfinite(difference.low):
        return f"{difference.mean:+.3f} (1 seed)"
    return f"{difference.mean:+.3f} [{difference.low:+.3f}, {difference.high:+.3f}]"


LEARNED = 0.5  # a method has learned a task where its seeds' mean final success reaches this


def _task_finding(experiment: OnlineExperiment, final: pd.DataFrame, task: str) -> str:
    """The task's best method at the last evaluation, and whether any method learned it at all:
    where none did, the claims are not tested at this budget (not contradicted either)."""
    means = final[final["task"] == task].groupby("method")[["episodic_reward", "success_rate"]].mean()
    top = means["episodic_reward"].max()
    best = means[np.isclose(means["episodic_reward"], top)]  # ties named, not ranked
    line = f"- {experiment.tasks[task]}: the highest final episodic reward is " + " and ".join(
        f"{experiment.methods[method]}'s {row.episodic_reward:.3f} (success {100 * row.success_rate:.0f}%)"
        for method, row in best.iterrows()
    )
    if experiment.untested_without_success and means["success_rate"].max() < LEARNED:
        return (
            line
            + f"; no method's seeds succeed {100 * LEARNED:.0f}% of the time at this budget, so the paper's "
            "claims on this task are not tested here (neither confirmed nor contradicted)."
        )
    return line + "."


def _seeds_run(final: pd.DataFrame) -> str:
    """How many seeds each method ran: one number where they all ran the same seeds."""
    counts = final.groupby(["task", "method"])["seed"].nunique()
    if counts.min() == counts.max():
        return f"{counts.min()} seeds of every method"
    return f"{counts.min()} to {counts.max()} seeds a method (the table says which)"


PLURAL = {"agrees": "agree", "contradicts": "contradict"}


def _verdict_counts(verdicts: dict[str, list[str]]) -> list[str]:
    """How the claims came out, one count per kind of verdict, for each measure of `verdicts`."""
    if not any(verdicts.values()):
        return []
    counts = []
    for when, given in verdicts.items():
        tally = pd.Series(given).value_counts()
        counts.append(
            f"{when}: "
            + ", ".join(
                f"{tally[v]} {v if tally[v] == 1 else PLURAL.get(v, v)}"
                for v in ("agrees", "inconclusive", "contradicts")
                if v in tally
            )
        )
    n_claims = len(next(iter(verdicts.values())))
    return [f"- Of the paper's {n_claims} claims judged here, {'; '.join(counts)}."]


def render(experiment: OnlineExperiment, curves: pd.DataFrame, runs: pd.DataFrame, command: str):
    """The report's markdown and its figure, from the two results tables."""
    final = final_rewards(curves)
    tasks = [task for task in experiment.tasks if task in set(final["task"])]
    methods = [method for method in experiment.methods if method in set(final["method"])]
    names, task_names = experiment.methods, experiment.tasks
    budgets = final.groupby("task")["step"].max()
    lines = [
        f"# {experiment.title}",
        "",
        f"`{command}`",
        "",
        f"Rebuilt from the committed results tables in [data/](data/) (made by `{experiment.make_target}`:"
        f" `sepsis-rl {experiment.name}` commands, {_seeds_run(final)}; the commands are in the"
        f" Makefile). {experiment.learner}; each seed is measured at its last evaluation and by its mean"
        " over all evaluations (the area under its curve: how fast it learned).",
        "",
        "## The paper beside ours",
        "",
        "The paper's numbers as printed, at the env steps it names; ours mean ± sd over seeds at our"
        f" budget ({', '.join(f'{task_names[t]} {int(budgets[t]):,}' for t in tasks)} env steps a seed).",
        "",
    ]
    rows = []
    for task in tasks:
        for method in methods:
            own = final[(final["task"] == task) & (final["method"] == method)]
            if own.empty:
                continue
            rows.append(
                [
                    task_names[task],
                    names[method],
                    experiment.paper.get((task, method), "-"),
                    _mean_sd(own["episodic_reward"]),
                    _mean_sd(own["mean_over_evaluations"]),
                    _mean_sd(own["success_rate"]),
                    f"{own['seed'].nunique()} at {int(own['step'].max()):,} steps",
                ]
            )
    header = [
        "task",
        "method",
        "paper",
        "ours: final",
        "ours: mean over evaluations",
        "final success",
        "seeds",
    ]
    lines += [markdown_table(header, rows), ""]
    claim_rows = []
    verdicts = {"at the last evaluation": [], "averaged over the evaluations": []}
    for task in tasks:
        for better, worse in experiment.claims:
            a = final[(final["task"] == task) & (final["method"] == better)].set_index("seed")
            b = final[(final["task"] == task) & (final["method"] == worse)].set_index("seed")
            seeds = sorted(set(a.index) & set(b.index))
            if not seeds:
                continue
            cells = []
            for column, given in zip(("episodic_reward", "mean_over_evaluations"), verdicts.values()):
                difference = paired_difference(
                    a.loc[seeds, column].to_numpy(), b.loc[seeds, column].to_numpy()
                )
                given.append(agreement(difference, +1))
                cells += [_interval(difference), given[-1]]
            claim_rows.append([task_names[task], f"{names[better]} above {names[worse]}", len(seeds), *cells])
    lines += [
        "## The paper's claims, paired over seeds",
        "",
        "The difference in episodic reward between two methods on the same seeds, at the last evaluation"
        ' and averaged over all evaluations, with its 95% t interval over the seeds; "agrees" or'
        ' "contradicts" only where the interval excludes zero.',
        "",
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
    lines += [
        "## What the numbers say",
        "",
        *[_task_finding(experiment, final, task) for task in tasks],
        *_verdict_counts(verdicts),
        "",
    ]
    missing = [task_names[task] for task in experiment.tasks if task not in tasks]
    if missing:
        lines += [
            f"Not yet run: {', '.join(missing)} (`{experiment.make_target}` resumes where it stopped).",
            "",
        ]
    speed = runs.groupby(["task", "method"])["steps_per_second"].mean().unstack("method")
    lines += [
        "## Training speed",
        "",
        "Env steps/s with the learner's updates over each whole run (evaluation excluded), mean over"
        " seeds; two runs shared the 2 cores at a time. The side-by-side benchmark is in"
        f" [benchmarks/{experiment.name}.md](../benchmarks/{experiment.name}.md).",
        "",
        markdown_table(
            ["task", *[names[m] for m in methods]],
            [
                [task_names[task], *[f"{speed.loc[task].get(m, float('nan')):.0f}" for m in methods]]
                for task in tasks
            ],
        ),
        "",
        f"![learning curves](figures/{Path(experiment.report).stem}.png)",
        "",
    ]
    return "\n".join(lines), figure(experiment, curves, tasks, methods)


def figure(experiment: OnlineExperiment, curves: pd.DataFrame, tasks: list[str], methods: list[str]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 3.6), squeeze=False)
    for axis, task in zip(axes[0], tasks):
        for method in methods:
            frame = curves[(curves["task"] == task) & (curves["method"] == method)]
            if frame.empty:
                continue
            by_step = frame.groupby("step")["episodic_reward"]
            mean, sd = by_step.mean(), by_step.std(ddof=1).fillna(0.0)
            axis.plot(mean.index, mean.to_numpy(), label=experiment.methods[method])
            axis.fill_between(mean.index, (mean - sd).to_numpy(), (mean + sd).to_numpy(), alpha=0.2)
        axis.set_title(experiment.tasks[task])
        axis.set_xlabel("env steps")
        axis.set_ylim(*experiment.ylim)
    axes[0][0].set_ylabel("episodic reward (mean ± sd over seeds)")
    axes[0][-1].legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def write_report(experiment: OnlineExperiment, run: Path | None, out: Path, command: str) -> Path:
    """Gather `run` into out/<experiment>/data/ (unless `run` is None: render what is there), then
    write out/<experiment>/<report> and its figure."""
    folder = out / experiment.name
    if run is not None:
        gather(experiment, run, folder / "data")
    curves, runs = read_tables(folder / "data")
    markdown, fig = render(experiment, curves, runs, command)
    save_figure(folder / "figures" / f"{Path(experiment.report).stem}.png", fig)
    return write_text(folder / experiment.report, markdown)
