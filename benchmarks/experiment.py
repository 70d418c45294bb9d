"""Benchmark the experiment grid, in three parts, each a section of reports/benchmarks/experiment.md.

    .venv/bin/python benchmarks/experiment.py [--part all|executors|paper|scaling] [--workers 2]
        [--grid-config pipelines/configs/paper_small.toml] [--executor-cells GLOB] [--jobs 400]
        [--paper-config pipelines/configs/paper.toml] [--paper-run runs/benchmark-paper]
        [--paper-only GLOBS] [--collect-only] [--render-only]
        [--scaling-seeds 1,5,10,20] [--scaling-steps 2000] [--scaling-evaluate-seeds 10]
        [--scaling-only both|train|evaluate]

`--part executors`: the same cells of a grid (`--executor-cells`, by default paper_small.toml's
Figure 3 learners on the hand reward, all its seeds) with the local pool and with Ray, side by side, the shared stages made once before; and
each executor's own cost (its start, and a no-op job); its table is
reports/benchmarks/data/experiment-executors.csv.

`--part paper`: the paper's grid (paper.toml: Table 5's 17,898 stays, 30,000 reward-model and
70,000 policy steps, 10 seeds, ground truth on 2,000 patients, FQE with its refits) run for real
in `--paper-run`, resumable: `--paper-only` runs the groups matching its globs this sitting, and a
later sitting goes on where it stopped (`--collect-only` reads a sitting cut short). The section
is built from the grid's stored timings (`pipelines.studies.experiment.grid_timing`), kept in reports/benchmarks/data/experiment-paper.csv
beside the report, so `--render-only` rebuilds every section without the run folder: (a) d3qn-ec on the
preference reward with the shared stages it needs, (b) Figure 3's learners, (c) the whole grid,
its groups not yet run counted and estimated from the measured groups of the same learner.

`--part scaling`: on the paper run's cohort (its preprocess and KNN search done), train-policy of
d3qn-ec on the hand reward with 1, 5, 10 and 20 stacked seeds at `--scaling-steps` and three times
that (their difference is the cost per step, the rest the fixed cost: k-means from the run's
cache, compile), and evaluate of 1 seed's policy against `--scaling-evaluate-seeds` seeds'
policies in one report (evaluate's defaults with the grid's ground truth), side by side in one
run; its table is reports/benchmarks/data/experiment-scaling.csv.

`--part all` runs the three; one part rewrites its own section and keeps the others.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import pandas as pd
import torch
from machine import load_note, shared_note, write_sections

from pipelines.run.artifacts import RunFolder, write_text
from pipelines.stages.config import TrainPolicyConfig
from pipelines.stages.evaluate import EVALUATE_PHASES, run_evaluate
from pipelines.stages.train_policy import run_train_policy
from pipelines.studies.executors import LocalExecutor, RayExecutor
from pipelines.studies.experiment import (
    ExperimentConfig,
    RewardSetting,
    grid_timing,
    run_experiment,
)
from sepsis_rl.config import build_config
from sepsis_rl.markdown import markdown_table

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "pipelines" / "configs"
GRID_CELLS = "*-hand-s*"  # Figure 3's learners on the hand reward: no reward model needed
PREPARE_CELL = "d3qn-hand-s0"  # the prepared run's one cell (preprocess and the KNN physician come with it)
OURS = ("d3qn-ec", "preference")  # (a): our method, on the default reward setting
HEADINGS = {
    "executors": "Cells per hour",
    "paper": "The paper's grid at Table 5's scale",
    "scaling": "Scaling",
}
GOALS_MINUTES = {"a": 8, "b": 40, "c": 240}  # issue 20's goals on 2 cores


# ---- executors ----------------------------------------------------------------------------------
def executor_rows(scratch: Path, grid_config: Path, workers: int, cells: str) -> list[tuple[str, int, float]]:
    """(executor, cells, seconds) of the grid's cells matching the glob `cells` on copies of one
    prepared run folder."""
    config = build_config(ExperimentConfig, grid_config)
    prepared = RunFolder(scratch / "prepared")
    run_experiment(config, prepared, LocalExecutor(workers), only=PREPARE_CELL, quiet=True)
    rows = []
    for name, executor in (("local", LocalExecutor(workers)), ("ray", RayExecutor(None, workers))):
        run = RunFolder(scratch / name)
        shutil.copytree(prepared.root, run.root, symlinks=True)
        shutil.rmtree(run.root / "experiment" / "cells")  # every cell to run again, the shared stages kept
        started = time.perf_counter()
        summary = run_experiment(config, run, executor, only=cells, quiet=True)
        seconds = time.perf_counter() - started
        if summary["failed"]:
            raise RuntimeError(f"{name}: {summary}")
        rows.append((name, int(summary["cells"].split()[0]), seconds))
    return rows


def overhead_rows(workers: int, jobs: int) -> list[tuple[str, float, float]]:
    """(executor, seconds to start it, seconds per no-op job on it once started). The pool starts
    anew for every map: its start is one job's time; Ray's is `ray.init`, timed on its own, and its
    jobs then run on the instance already up."""
    import ray

    def run(executor, count: int) -> float:
        started = time.perf_counter()
        outcomes = list(executor.map(math.sqrt, [float(index) for index in range(count)]))
        assert all(outcome.error is None for _, outcome in outcomes)
        return time.perf_counter() - started

    one, many = run(LocalExecutor(workers), 1), run(LocalExecutor(workers), jobs + 1)
    rows = [("local", one, (many - one) / jobs)]
    started = time.perf_counter()
    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    start = time.perf_counter() - started
    try:
        one, many = run(RayExecutor(None, workers), 1), run(RayExecutor(None, workers), jobs + 1)
    finally:
        ray.shutdown()
    rows.append(("ray", start, (many - one) / jobs))
    return rows


def executors_part(args: argparse.Namespace) -> str:
    table_path = args.out.parent / "data" / "experiment-executors.csv"
    if not args.render_only:
        load_start = os.getloadavg()[0]
        with tempfile.TemporaryDirectory() as scratch:
            grid = executor_rows(Path(scratch), args.grid_config, args.workers, args.executor_cells)
            overhead = overhead_rows(args.workers, args.jobs)
        seeds = len(build_config(ExperimentConfig, args.grid_config).seeds)
        rows = [
            {"executor": name, "cells": cells, "wall_seconds": seconds, "start_seconds": start,
             "job_seconds": per_job, "seeds": seeds, "workers": args.workers, "glob": args.executor_cells,
             "load_start": load_start,
             "load_end": os.getloadavg()[0]}
            for (name, cells, seconds), (_, start, per_job) in zip(grid, overhead)
        ]  # fmt: skip
        table_path.parent.mkdir(parents=True, exist_ok=True)
        write_text(table_path, pd.DataFrame(rows).to_csv(index=False))
    command = (
        f"`.venv/bin/python benchmarks/experiment.py --part executors --workers {args.workers} "
        f"--executor-cells '{args.executor_cells}'`; "
        f"`--render-only` rebuilds it from {_relative(table_path)}"
    )
    return render_executors(pd.read_csv(table_path), command, _machine(load=False))


def render_executors(table: pd.DataFrame, command: str, machine: str) -> str:
    local = float(table.loc[table["executor"] == "local", "wall_seconds"].iloc[0])
    first = table.iloc[0]

    def per_job(seconds: float) -> str:
        # a negative difference: the pool's start varies more than 400 jobs cost
        return f"{1000 * seconds:.1f}" if seconds >= 0 else "below the start's noise"

    return "\n".join(
        [
            f"## {HEADINGS['executors']}: the same grid with each executor\n",
            f"Regenerate: {command}\n",
            f"paper_small.toml's cells `{first['glob']}` (learners on the hand reward, "
            f"{int(first['seeds'])} seeds), the shared stages made once before, {int(first['workers'])} "
            f"workers; each group trains its seeds and evaluates them with ground truth. {machine} "
            f"1-minute load average {first['load_start']:.1f} at the start, {first['load_end']:.1f} at the end"
            + shared_note(max(first["load_start"], first["load_end"]))
            + ".\n",
            markdown_table(
                ["executor", "cells", "wall s", "cells per hour", "time / local's"],
                (
                    [
                        row.executor,
                        row.cells,
                        f"{row.wall_seconds:.1f}",
                        f"{3600 * row.cells / row.wall_seconds:.0f}",
                        f"{row.wall_seconds / local:.2f}",
                    ]
                    for row in table.itertuples()
                ),  # fmt: skip
                align="lrrrr",
            ),
            "",
            "The executor's own cost:\n",
            markdown_table(
                ["executor", "start (pool: with one no-op job), s", "each further no-op job, ms"],
                (
                    [row.executor, f"{row.start_seconds:.2f}", per_job(row.job_seconds)]
                    for row in table.itertuples()
                ),
                align="lrr",
            ),
            "",
            "Against groups of minutes, either executor's cost is small; the start (spawning workers "
            "that import torch, or a Ray instance) is paid once per grid phase.\n",
        ]
    )


# ---- the paper's grid ---------------------------------------------------------------------------
def paper_part(args: argparse.Namespace) -> str:
    table_path = args.out.parent / "data" / "experiment-paper.csv"
    config = build_config(ExperimentConfig, args.paper_config)
    if not args.render_only:
        run = RunFolder(args.paper_run)
        if not args.collect_only:
            run_experiment(config, run, LocalExecutor(args.workers), only=args.paper_only)
        table = grid_timing(config, run.root)
        table["workers"] = args.workers
        if table_path.is_file():
            table = keep_fresh_timings(pd.read_csv(table_path), table)
        table_path.parent.mkdir(parents=True, exist_ok=True)
        write_text(table_path, table.to_csv(index=False))
    timing = pd.read_csv(table_path)
    command = (
        f"`.venv/bin/python benchmarks/experiment.py --part paper --paper-config "
        f"{_relative(args.paper_config)} --workers {args.workers} [--paper-only GLOBS]` in sittings "
        "(one run folder, `--paper-run`); `--render-only` rebuilds this section from "
        f"{_relative(table_path)}"
    )
    return render_paper(timing, command, _machine())


def keep_fresh_timings(kept: pd.DataFrame, collected: pd.DataFrame) -> pd.DataFrame:
    """`collected` (the run folder's timings now), except that a row measured in `kept` stays where
    the run folder has not run it (a sitting in another or a new run folder must not erase what was
    measured), and a group measured in `kept` keeps that time unless the collected one is fresh
    (its evaluate read no FQE fit from the cache): a group rerun on cached fits, or one whose count
    predates the column, would otherwise replace a fresh measurement by a shorter one."""
    measured = kept[kept["done"].astype(bool) & kept["wall_seconds"].notna()]
    measured = measured.set_index(["kind", "name"])
    if "fqe_fits_cached" not in measured:
        measured = measured.assign(fqe_fits_cached=None)
    rows = []
    for row in collected.to_dict("records"):
        key = (row["kind"], row["name"])
        fresh = row.get("fqe_fits_cached") == 0
        if key in measured.index and (not row["done"] or (row["kind"] == "group" and not fresh)):
            row = {**row, **measured.loc[key].to_dict(), "kind": row["kind"], "name": row["name"]}
        rows.append(row)
    return pd.DataFrame(rows, columns=collected.columns)


def _relative(path: Path) -> str:
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def render_paper(timing: pd.DataFrame, command: str, machine: str) -> str:
    """The section from a grid's timing table (`grid_timing`'s columns, and `workers`)."""
    stages = timing[timing["kind"] != "group"]
    groups = timing[timing["kind"] == "group"]
    seconds = lambda frame: float(frame["wall_seconds"].fillna(0).sum())  # noqa: E731
    done = groups[groups["done"].astype(bool) & groups["wall_seconds"].notna()]
    workers = int(timing["workers"].iloc[0]) if "workers" in timing and len(timing) else 1

    def share_of(frame: pd.DataFrame) -> str:
        total = frame[["train_seconds", "evaluate_seconds", "curve_seconds"]].sum()
        whole = float(total.sum()) or 1.0
        shares = ", ".join(
            f"{name} {100 * total[f'{name}_seconds'] / whole:.0f}%" for name in ("train", "evaluate", "curve")
        )
        return shares + _evaluate_split(frame)

    stage_rows = [
        [row.kind, row.name, _seconds(row.wall_seconds) if row.done else "not run"]
        for row in stages.itertuples()
    ]
    copies = _copies(done)
    group_rows = [
        [
            f"{row.name} (copies {row.same_as}: the same reward)" if copies[row.Index] else row.name,
            int(row.seeds),
            _threads(row.threads),
            _seconds(row.train_seconds),
            _seconds(row.evaluate_seconds),
            _seconds(row.curve_seconds),
            _seconds(row.wall_seconds),
            _cached(getattr(row, "fqe_fits_cached", None)),
        ]
        for row in done.itertuples()
    ]
    # (a): the shared stages our method needs (preprocess, the search, its setting) and its group
    default_setting = RewardSetting().id
    ours = done[done["name"] == f"{default_setting}/{OURS[0]}-{OURS[1]}"]
    first_setting = stages[(stages["kind"] == "setting") & (stages["name"] == default_setting)]
    shared = stages[stages["kind"] == "stage"]
    lines = [
        f"## {HEADINGS['paper']}, measured\n",
        f"Regenerate: {command}\n",
        "paper.toml (Table 5: 17,898 stays, 30,000 reward-model steps with early stopping on the "
        "validation log-loss, 70,000 policy steps, 10 seeds, ground truth on 2,000 new patients, FQE "
        "with 4 refits per policy, the paper protocol), run by `sepsis-rl experiment` with "
        f"{workers} worker(s). {machine} Each group trains its seeds stacked (one process; train-policy keeps "
        "one torch thread) and evaluates them in one report (FQE of every seed's policy and refits "
        "stacked, a rollout per policy and form).\n",
        "Shared stages, once per grid (a reward setting fits every reward model its cells need and relabels):\n",
        markdown_table(["kind", "stage", "wall s"], stage_rows, align="llr"),
        "",
        "Groups run (train-policy, evaluate and the training curves of Figure 7 where the block asks):\n",
        markdown_table(
            ["group", "seeds", "threads", "train s", "evaluate s", "curves s", "wall s", "FQE fits cached"],
            group_rows,
            align="lrrrrrrr",
        )
        if group_rows
        else "No group has run yet.",
        "",
        "A group's evaluate reads from the run's cache any FQE fit made before of the same policy "
        "(docs/evaluation.md): a time with cached fits (last column; `?` where the run predates the "
        "count) is below a fresh run's, so a collection replaces a kept time only by a fresh one.\n",
    ]
    verdicts = []
    if len(ours):
        total_a = seconds(shared) + seconds(first_setting) + seconds(ours)
        verdicts.append(
            _goal_line(
                "(a) d3qn-ec on the preference reward, 10 seeds, shared stages included",
                total_a,
                GOALS_MINUTES["a"],
                f"the group {seconds(ours):.0f} s ({share_of(ours)}), its reward setting "
                f"{seconds(first_setting):.0f} s (all of that setting's reward models), preprocess and the "
                f"KNN search {seconds(shared):.0f} s" + _cache_note(ours),
            )
        )
    # (b) and (c) sum the groups one after another; `workers` groups at a time take about that
    # sum over the workers while the groups keep them all busy
    figure3 = groups[groups["blocks"].fillna("").str.contains("figure3")]
    figure3_done = done[done["blocks"].fillna("").str.contains("figure3")]
    if len(figure3_done):
        missing = len(figure3) - len(figure3_done)
        serial = seconds(shared) + seconds(first_setting) + seconds(figure3_done)
        wall = seconds(shared) + seconds(first_setting) + seconds(figure3_done) / workers
        what = f"(b) Figure 3's learners, {len(figure3_done)} of its {len(figure3)} groups run"
        parts = (
            f"the groups {seconds(figure3_done):.0f} s one after another ({share_of(figure3_done)}), "
            f"about {wall / 60:.1f} minutes with {workers} worker(s)" + _cache_note(figure3_done)
        )
        if missing and wall > 60 * GOALS_MINUTES["b"]:  # the groups run alone already exceed it
            verdicts.append(
                f"- {what}: {serial / 60:.1f} minutes so far; {parts}; the goal ({GOALS_MINUTES['b']} minutes) "
                f"is missed by {wall / 60 - GOALS_MINUTES['b']:.1f} minutes already, before its other "
                f"{missing} groups."
            )
        elif missing:
            verdicts.append(
                f"- {what}: {serial / 60:.1f} minutes so far; {parts}; no verdict until its other "
                f"{missing} groups have run (goal {GOALS_MINUTES['b']} minutes)."
            )
        else:
            verdicts.append(_goal_line(what, wall, GOALS_MINUTES["b"], parts))
    estimate, unmeasured = _remaining(groups, done[~copies])
    measured_c = seconds(stages) + seconds(done)
    remaining_stages = len(stages) - int(stages["done"].astype(bool).sum())
    verdicts.append(
        f"- (c) the whole grid: {len(done)} of {len(groups)} groups and "
        f"{len(stages) - remaining_stages} of {len(stages)} shared stages run, {measured_c / 60:.1f} "
        f"minutes measured one after another"
        + (f" ({int(copies.sum())} of them copied from a twin setting's, no time)" if copies.any() else "")
        + f"; the {len(groups) - len(done)} groups left would take about "
        f"{estimate / 60:.0f} more minutes at the measured groups' times of the same learner"
        + (f" ({unmeasured} of them of a learner not yet measured, not counted)" if unmeasured else "")
        + (f", and {remaining_stages} reward settings are still to fit" if remaining_stages else "")
        + f", about {(measured_c + estimate) / workers / 60:.0f} minutes in all with {workers} worker(s) "
        f"(goal {GOALS_MINUTES['c'] / 60:.0f} hours)."
    )
    lines += ["Against issue 20's goals on 2 cores:\n", *verdicts, ""]
    return "\n".join(lines)


def _goal_line(what: str, total: float, goal_minutes: float, parts: str) -> str:
    verdict = "met" if total <= 60 * goal_minutes else f"missed by {total / 60 - goal_minutes:.1f} minutes"
    return f"- {what}: {total / 60:.1f} minutes (goal {goal_minutes}: {verdict}); {parts}."


def _copies(done: pd.DataFrame) -> pd.Series:
    """True for the groups that copied a twin setting's results (`grid_timing`'s `same_as`): they
    took no time, and measure no learner's."""
    same_as = done["same_as"] if "same_as" in done else pd.Series(None, index=done.index, dtype=object)
    return same_as.notna()


def _remaining(groups: pd.DataFrame, measured_groups: pd.DataFrame) -> tuple[float, int]:
    """Seconds the groups not run would take at the mean measured time of a group of the same
    learner and number of seeds (`measured_groups`: those run, copies left out), and how many of
    them have no such measurement. A group that will copy a twin's is counted at full cost: that is
    known only once its setting is fitted."""
    measured = measured_groups.groupby(["algo", "seeds"])["wall_seconds"].mean()
    done = groups[groups["done"].astype(bool) & groups["wall_seconds"].notna()]
    left = groups[~groups.index.isin(done.index)]
    known = [measured.get((row.algo, row.seeds)) for row in left.itertuples()]
    return float(sum(value for value in known if value is not None)), sum(value is None for value in known)


def _seconds(value) -> str:
    return "" if value is None or pd.isna(value) else f"{float(value):,.0f}"


def _cached(value) -> str:
    return "?" if value is None or pd.isna(value) else f"{int(value)}"


def _evaluate_split(frame: pd.DataFrame) -> str:
    """Evaluate's time by phase (its timing.json) over those of `frame`'s groups that stored it
    (groups run before timing.json existed did not)."""
    columns = [f"evaluate_{phase}_seconds" for phase in EVALUATE_PHASES]
    known = frame.reindex(columns=columns).apply(pd.to_numeric, errors="coerce").dropna()
    if not len(known):
        return ""
    total = known.sum()
    whole = float(total.sum()) or 1.0
    over = (
        ""
        if len(known) == len(frame)
        else f", over the {len(known)} of these {len(frame)} groups that stored it"
    )
    return f"; evaluate by phase{over}: " + ", ".join(
        f"{phase.replace('_', ' ')} {100 * total[column] / whole:.0f}%"
        for phase, column in zip(EVALUATE_PHASES, columns)
    )


def _cache_note(frame: pd.DataFrame) -> str:
    """What a sum of `frame`'s groups leaves out: the FQE fits some of them read from the cache."""
    cached = pd.to_numeric(frame.get("fqe_fits_cached", pd.Series(dtype=float)), errors="coerce")
    if not (cached > 0).any():
        return ""
    return (
        f" ({int((cached > 0).sum())} of these groups read {int(cached.sum())} FQE fits from the cache: "
        "a fresh run takes longer)"
    )


def _threads(value) -> str:
    return "" if value is None or pd.isna(value) else f"{int(value)}"


# ---- scaling ------------------------------------------------------------------------------------
def scaling_part(args: argparse.Namespace) -> str:
    table_path = args.out.parent / "data" / "experiment-scaling.csv"
    if not args.render_only:
        table = scaling_table(args)
        if args.scaling_only != "both":  # the other kind's rows kept from the table as it was
            kept = pd.read_csv(table_path)
            table = pd.concat([kept[kept["what"] != args.scaling_only], table], ignore_index=True)
        table_path.parent.mkdir(parents=True, exist_ok=True)
        write_text(table_path, table.to_csv(index=False))
    command = (
        f"`.venv/bin/python benchmarks/experiment.py --part scaling --paper-run DIR "
        f"--scaling-seeds {args.scaling_seeds} --scaling-steps {args.scaling_steps} "
        f"--scaling-evaluate-seeds {args.scaling_evaluate_seeds}` (`--scaling-only train` or `evaluate` reruns "
        f"one kind, keeping the other's rows); `--render-only` rebuilds it from "
        f"{_relative(table_path)}. DIR: a run folder of paper.toml's grid (`--part paper`), whose cohort and "
        "KNN search it reuses"
    )
    return render_scaling(pd.read_csv(table_path), command, _machine())


def scaling_table(args: argparse.Namespace) -> pd.DataFrame:
    """Rows (what, seeds, steps, compile, wall_seconds): train-policy at two lengths per number of seeds,
    evaluate of 1 and of n seeds' policies, on the paper run's cohort."""
    config = build_config(ExperimentConfig, args.paper_config)
    run = RunFolder(args.paper_run)
    if not run.split("train").is_file():
        raise SystemExit(f"--paper-run {args.paper_run}: no preprocessed cohort; run --part paper first")
    rows = []
    short, long = args.scaling_steps, 3 * args.scaling_steps
    seeds_list = [int(value) for value in args.scaling_seeds.split(",")]
    # a first, untimed run fills the k-means and compile caches, so every timed run pays the same
    # warm fixed cost (as every group after a grid's first does)
    runs = [(1, short, False)] + [(n_seeds, steps, True) for n_seeds in seeds_list for steps in (short, long)]
    for n_seeds, steps, timed in runs if args.scaling_only != "evaluate" else []:
        train = TrainPolicyConfig(
            algo="d3qn-ec",
            reward="hand",
            seeds=list(range(n_seeds)),
            steps=steps,
            device="cpu",
            algo_config=config.algo_configs.get("d3qn-ec", {}),
            compile=args.compile,  # on: as the paper's 70,000 steps run (auto: on from 10,000)
            name=f"scaling-{steps}",
        )
        started = time.perf_counter()
        run_train_policy(train, run, quiet=True)
        if timed:
            rows.append(
                {
                    "what": "train",
                    "seeds": n_seeds,
                    "steps": steps,
                    "compile": args.compile,
                    "wall_seconds": time.perf_counter() - started,
                }
            )
    torch.set_num_threads(os.cpu_count() or 1)  # evaluate as the CLI runs it (train-policy kept one)
    settings = config.evaluate
    for n_seeds in (1, args.scaling_evaluate_seeds) if args.scaling_only != "train" else ():
        policies = [str(run.policies / f"scaling-{long}-s{seed}") for seed in range(n_seeds)]
        evaluate = settings.model_copy(
            update={"policies": policies, "name": f"scaling-{n_seeds}", "device": "cpu", "pool_seeds": False}
        )
        for fit in (run.eval / ".cache").glob("fqe-*"):  # every FQE fit anew (the KNN search kept)
            fit.unlink()
        started = time.perf_counter()
        run_evaluate(evaluate, run, quiet=True)
        rows.append(
            {
                "what": "evaluate",
                "seeds": n_seeds,
                "steps": long,
                "compile": args.compile,
                "wall_seconds": time.perf_counter() - started,
                "threads": torch.get_num_threads(),
                "fqe": f"{settings.fqe.n_iterations} x {settings.fqe.steps_per_iteration} steps, "
                f"{settings.fqe_refits} refits per policy",
                "ground_truth_patients": settings.ground_truth_patients if settings.ground_truth else 0,
            }
        )
    return pd.DataFrame(rows)


def render_scaling(table: pd.DataFrame, command: str, machine: str) -> str:
    train = table[table["what"] == "train"]
    evaluated = table[table["what"] == "evaluate"]
    evaluate = evaluated.set_index("seeds")["wall_seconds"]
    short, long = int(train["steps"].min()), int(train["steps"].max())
    rows, per_step = [], {}
    for n_seeds, runs in train.groupby("seeds"):
        at = runs.set_index("steps")["wall_seconds"]
        rate = (at[long] - at[short]) / (long - short)
        per_step[n_seeds] = rate
        fixed = max(at[long] - rate * long, 0.0)
        rows.append(
            [
                n_seeds,
                f"{at[short]:.1f}",
                f"{at[long]:.1f}",
                f"{1000 * rate:.2f}",
                f"{fixed:.1f}",
                f"{(fixed + rate * 70_000) / 60:.1f}",
            ]
        )
    one = min(per_step)
    lines = [
        f"## {HEADINGS['scaling']}: stacked seeds against one, measured side by side\n",
        f"Regenerate: {command}\n",
        f"On the paper grid's cohort. {machine} train-policy of d3qn-ec on the hand reward, "
        f"{'compiled' if (train['compile'] == 'on').all() else 'eager'}, at {short:,} and {long:,} steps: the difference is the cost per step, the "
        "rest the fixed cost (the k-means memory from the run's cache, the compile, writing the folders).\n",
        markdown_table(
            [
                "stacked seeds",
                f"{short:,} steps, s",
                f"{long:,} steps, s",
                "ms per step",
                "fixed, s",
                "at 70,000 steps, minutes",
            ],
            rows,
            align="rrrrrr",
        ),
        "",
    ]
    ratios = []
    for n_seeds in sorted(per_step):
        if n_seeds == one:
            continue
        ratios.append(
            f"- train, {n_seeds} seeds against {one}: {per_step[n_seeds] / per_step[one]:.2f}x per step"
            + (_goal(per_step[n_seeds] / per_step[one], 2.5) if n_seeds == 10 else "")
        )
    many = [seeds for seeds in evaluate.index if seeds != 1]
    if 1 in evaluate.index and many:
        n, setting = many[0], evaluated.iloc[0]
        ratios.append(
            f"- evaluate (FQE {setting['fqe']}, the bootstrap, ground truth on "
            f"{int(setting['ground_truth_patients']):,} patients, the KNN physician cached, "
            f"{int(setting['threads'])} torch threads as the CLI), {n} seeds' policies in one report "
            f"against 1: {evaluate[n]:.0f} s against {evaluate[1]:.0f} s, {evaluate[n] / evaluate[1]:.2f}x"
            + (_goal(evaluate[n] / evaluate[1], 3.0) if n == 10 else "")
        )
    lines += ratios + [""]
    return "\n".join(lines)


def _goal(ratio: float, most: float) -> str:
    return f" (goal: at most {most:g}x: {'met' if round(ratio, 2) <= most else 'missed'})"


def _machine(load: bool = True) -> str:
    machine = f"Machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}"
    return machine + (f", {load_note('when this part ended')}." if load else ".")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=["all", *HEADINGS], default="all")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--grid-config", type=Path, default=CONFIGS / "paper_small.toml", help="executors' grid"
    )
    parser.add_argument("--jobs", type=int, default=400, help="no-op jobs per executor")
    parser.add_argument(
        "--executor-cells", default=GRID_CELLS, help="executors: the grid's cells timed (a glob)"
    )
    parser.add_argument("--paper-config", type=Path, default=CONFIGS / "paper.toml")
    parser.add_argument("--paper-run", type=Path, default=ROOT / "runs" / "benchmark-paper")
    parser.add_argument("--paper-only", default=None, help="this sitting's groups: cell-id globs")
    parser.add_argument("--render-only", action="store_true", help="rebuild from the committed tables")
    parser.add_argument(
        "--collect-only",
        action="store_true",
        help="paper: the table from --paper-run as it stands, nothing run",
    )
    parser.add_argument("--scaling-seeds", default="1,5,10,20")
    parser.add_argument("--scaling-steps", type=int, default=2000)
    parser.add_argument("--scaling-evaluate-seeds", type=int, default=10)
    parser.add_argument(
        "--scaling-only",
        choices=["both", "train", "evaluate"],
        default="both",
        help="scaling: rerun one kind",
    )
    parser.add_argument("--compile", choices=["on", "off"], default="on", help="scaling's d3qn-ec")
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks" / "experiment.md")
    args = parser.parse_args()
    torch.set_num_threads(1)
    parts = {"executors": executors_part, "paper": paper_part, "scaling": scaling_part}
    write_sections(
        args.out,
        "Benchmark: the experiment grid",
        "experiment.py",
        HEADINGS,
        lambda name: parts[name](args),
        args.part,
    )


if __name__ == "__main__":
    main()
