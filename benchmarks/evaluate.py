"""Benchmark of `sepsis-rl evaluate`, in four parts, each a section of reports/benchmarks/evaluate.md.

Synthetic arrays shaped like the design's trajectory table (45 state columns, stays of 1..18
four-hour steps, 25 actions that depend on the state), policies D3QN trained briefly.

`--part policies`: `run_evaluate` with its defaults (the mixture form, FQE and its refits, the KNN
physician, the bootstrap) of `--policies` policies on a cohort of `--stays` stays (70 / 10 / 20%
train / val / test), side by side in one run: the first evaluate of the run (KNN searched, the
policies x (1 + refits) FQE fits stacked in one network), then with pi_b cached the FQE fits one
after another (each member fitted alone in a loop, as evaluate fitted them before they were
stacked) and stacked again. `--part large`: one policy's first evaluate, and again with pi_b
cached, on `--large-stays` stays. The FQE time inside each is timed apart, so the report can say
what the defaults' 300 steps per iteration would cost where the run used fewer (FQE's time is
mostly its gradient steps, linear in their number).

`--part paper-scale`: at the paper's scale (~200k train / ~25k val / ~50k test transitions), the
KNN physician policy (k = 300, fit + probabilities of every test state), the 1,000-resample patient
bootstrap of WDR, one FQE fit, the whole first `run_evaluate` of one saved D3QN policy, a second
`run_evaluate` of another policy on the same run (pi_b from the run's cache; its FQE fits are new),
the same without refits (a third policy), and a re-evaluation of the second policy under another
report name (every FQE fit from the cache).

`--part pace`: issue 20's goals for a user, measured with every default (FQE's 24 x 300 steps
unless --fqe-iterations / --fqe-steps shorten it: then no verdict) and the CLI's torch threads: `--policies` policies x `--stays` stays,
and one policy x `--large-stays` stays, each the first evaluate of its run.

`--part all` (the default) runs all four; one part rewrites its own section of `--out` and keeps the others.

    .venv/bin/python benchmarks/evaluate.py [--part all|policies|large|pace|paper-scale] [--stays 4000]
        [--policies 5] [--large-stays 17898] [--train 200000] [--val 25000] [--test 50000]
        [--fqe-iterations 24] [--fqe-steps 300]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from machine import load_note, write_sections

from pipelines.run import fqe_cache
from pipelines.run.artifacts import RunFolder
from pipelines.stages.config import EvaluateConfig
from pipelines.stages.evaluate import run_evaluate
from sepsis_rl.data.table import validate_trajectories
from sepsis_rl.data.views import StepLayout, logged_steps, transitions_from_table
from sepsis_rl.evaluation.behaviour import KNNBehaviourPolicy
from sepsis_rl.evaluation.bootstrap import bootstrap
from sepsis_rl.evaluation.config import FQEConfig, KNNBehaviourConfig
from sepsis_rl.evaluation.estimators import OffPolicyTerms, wdr
from sepsis_rl.evaluation.off_policy import FQEFit, fqe_model_terms
from sepsis_rl.markdown import markdown_table
from sepsis_rl.policy.d3qn import D3QN, D3QNConfig

N_STATES = 45


def trajectory_table(n_transitions: int, seed: int, first_stay: int) -> pd.DataFrame:
    """About `n_transitions` rows of whole stays."""
    lengths = np.random.default_rng(seed).integers(1, 19, size=n_transitions // 9)
    return stays_table(lengths[np.cumsum(lengths) <= n_transitions], seed, first_stay)


def stays_table(lengths: np.ndarray, seed: int, first_stay: int) -> pd.DataFrame:
    """One stay of each length in `lengths`."""
    rng = np.random.default_rng([seed, 1])
    stay = np.repeat(np.arange(len(lengths)) + first_stay, lengths)
    states = rng.normal(size=(len(stay), N_STATES)).astype(np.float32)
    iv_bin = np.clip((states[:, 0] + 2).astype(int) + rng.integers(-1, 2, size=len(stay)), 0, 4)
    vaso_bin = np.clip((states[:, 1] + 1).astype(int) + rng.integers(-1, 2, size=len(stay)), 0, 4)
    done = np.r_[stay[1:] != stay[:-1], True]
    died = np.repeat(rng.random(len(lengths)) < 0.2, lengths)
    terminal = np.where(done, np.where(died, -15.0, 15.0), 0.0)
    return pd.DataFrame(
        {
            "icustayid": stay,
            "step": np.concatenate([np.arange(length) for length in lengths]),
            **{f"s_f{index}": states[:, index] for index in range(N_STATES)},
            "action": 5 * iv_bin + vaso_bin,
            "done": done,
            "died": died,
            "reward_terminal": terminal,
            "reward_hand": terminal,
        }
    )


def timed(work):
    """(wall seconds, CPU seconds of this process over all its threads, result)."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = work()
    return (time.perf_counter() - wall, time.process_time() - cpu), result


class FQEPath:
    """Stands in for the FQE fits inside run_evaluate (fqe_cache's `fqe_model_terms`), timing them:
    stacked, as evaluate fits them, or each member alone, one fit after another (the path before
    the fits were stacked)."""

    def __init__(self) -> None:
        self.stacked, self.seconds = True, 0.0

    def __call__(self, train, test, pi_e_train, pi_e_test, fits, *settings):
        start = time.perf_counter()
        if self.stacked:
            found = fqe_model_terms(train, test, pi_e_train, pi_e_test, fits, *settings)
        else:
            found = [
                terms
                for fit in fits
                for terms in fqe_model_terms(train, test, pi_e_train, pi_e_test, [fit], *settings)
            ]
        self.seconds += time.perf_counter() - start
        return found


def machine_line(threads: int = 1) -> str:
    return (
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch threads "
        f"{threads}, Python {sys.version.split()[0]}."
    )


def run_with_policies(tables: dict[str, pd.DataFrame], n_policies: int, root: Path) -> RunFolder:
    """A run folder holding `tables` and `n_policies` D3QN policies (seeds 0..n-1 stacked, 200 steps)."""
    run = RunFolder(root)
    run.data.mkdir(parents=True)
    for split, frame in tables.items():
        frame.to_parquet(run.split(split))
    train = validate_trajectories(tables["train"], "train", ["reward_terminal"])
    learner = D3QN(D3QNConfig(steps=200, checkpoint_every=0), seeds=tuple(range(n_policies)))
    learner.fit(transitions_from_table(train, "terminal"))
    for policy in learner.split():
        policy.save(run.policies / f"d3qn-terminal-s{policy.seed}")
    return run


def cohort(n_stays: int, seed: int) -> dict[str, pd.DataFrame]:
    """`n_stays` stays split 70 / 10 / 20% into train, val and test, as preprocess splits them."""
    lengths = np.random.default_rng(seed).integers(1, 19, size=n_stays)
    cuts = np.round(np.cumsum([0.7, 0.1])[:2] * n_stays).astype(int)
    parts = np.split(lengths, cuts)
    return {
        split: stays_table(part, seed + index, first_stay=10**6 * index)
        for index, (split, part) in enumerate(zip(("train", "val", "test"), parts))
    }


class TimedEvaluates:
    """`run_evaluate` with its defaults, each call timed whole and its FQE fits apart (fqe_cache's
    `fqe_model_terms` stood in for by an `FQEPath`), every FQE fit made anew."""

    def __init__(self, fqe: FQEConfig) -> None:
        self.fqe, self.path, self.measured = fqe, FQEPath(), []

    def __enter__(self) -> TimedEvaluates:
        fqe_cache.fqe_model_terms = self.path
        return self

    def __exit__(self, *error) -> None:
        fqe_cache.fqe_model_terms = fqe_model_terms

    def __call__(self, name: str, label: str, run: RunFolder, policies: list[str], stacked: bool) -> None:
        for cached in (run.eval / ".cache").glob("fqe-*.npz"):
            cached.unlink()
        self.path.stacked, self.path.seconds = stacked, 0.0
        config = EvaluateConfig(policies=policies, device="cpu", name=name, fqe=self.fqe)
        seconds, _ = timed(lambda: run_evaluate(config, run, quiet=True))
        self.measured.append((label, seconds, self.path.seconds))

    def section(self, heading: str, command: str, sizes: dict[str, int]) -> list[str]:
        """The section's heading, command, setting, machine and table."""
        fqe, defaults = self.fqe, FQEConfig()
        scale = defaults.steps_per_iteration / fqe.steps_per_iteration
        rows = [
            [
                label,
                f"{wall:.1f}",
                f"{cpu:.1f}",
                f"{fqe_seconds:.1f}",
                f"{wall - fqe_seconds + scale * fqe_seconds:.0f}",
            ]
            for label, (wall, cpu), fqe_seconds in self.measured
        ]
        header = ["run_evaluate", "wall s", "CPU s", "of which FQE, wall s"]
        header.append(
            f"with FQE at {defaults.steps_per_iteration} steps per iteration, wall s (extrapolated: FQE's "
            "time x the ratio of steps, an upper bound as each iteration's target pass does not grow with them)"
        )
        return [
            f"## {heading}",
            "",
            f"Regenerate: `.venv/bin/python benchmarks/evaluate.py {command} --fqe-iterations "
            f"{fqe.n_iterations} --fqe-steps {fqe.steps_per_iteration}`",
            "",
            f"`run_evaluate` with its defaults (mixture form, KNN physician with k chosen on val, 1 + "
            f"{EvaluateConfig().fqe_refits} FQE fits per policy, 1,000 bootstrap resamples, report and "
            f"figures) on synthetic tables of {sizes['train']} / {sizes['val']} / {sizes['test']} train / "
            f"val / test transitions; FQE {fqe.n_iterations} iterations x {fqe.steps_per_iteration} steps "
            f"(the defaults: {defaults.n_iterations} x {defaults.steps_per_iteration}).",
            machine_line(),
            f"{load_note('at the end')}; CPU s counts this process's threads.",
            "",
            markdown_table(header, rows),
            "",
        ]


def policies_part(args: argparse.Namespace, fqe: FQEConfig) -> str:
    """`--policies` policies evaluated together: FQE stacked, and one fit after another."""
    fits = args.policies * (1 + EvaluateConfig().fqe_refits)
    shape = f"{args.policies} policies x {args.stays:,} stays"
    names = [f"d3qn-terminal-s{seed}" for seed in range(args.policies)]
    with TimedEvaluates(fqe) as evaluate, tempfile.TemporaryDirectory() as root:
        tables = cohort(args.stays, seed=0)
        run = run_with_policies(tables, args.policies, Path(root))
        evaluate(
            "first", f"first of the run, {shape}: KNN searched, {fits} FQE fits stacked", run, names, True
        )
        evaluate("loop", f"{shape}, pi_b cached: {fits} FQE fits one after another", run, names, False)
        evaluate("stacked", f"{shape}, pi_b cached: {fits} FQE fits stacked", run, names, True)
    (_, (loop_wall, _), loop_fqe), (_, (stacked_wall, _), stacked_fqe) = evaluate.measured[1:]
    lines = evaluate.section(
        "Several policies: FQE stacked against one fit after another",
        f"--part policies --stays {args.stays} --policies {args.policies}",
        {split: len(frame) for split, frame in tables.items()},
    )
    lines += [
        f"Stacking: FQE {loop_fqe:.1f} s one fit after another, {stacked_fqe:.1f} s stacked "
        f"({loop_fqe / stacked_fqe:.2f}x); the whole evaluate {loop_wall:.1f} s against {stacked_wall:.1f} s.",
        "",
    ]
    return "\n".join(lines)


def large_part(args: argparse.Namespace, fqe: FQEConfig) -> str:
    """One policy's first evaluate on a cohort of `--large-stays` stays."""
    fits = 1 + EvaluateConfig().fqe_refits
    with TimedEvaluates(fqe) as evaluate, tempfile.TemporaryDirectory() as root:
        tables = cohort(args.large_stays, seed=1)
        run = run_with_policies(tables, 1, Path(root))
        label = (
            f"first of the run, 1 policy x {args.large_stays:,} stays: KNN searched, {fits} FQE fits stacked"
        )
        evaluate("large", label, run, ["d3qn-terminal-s0"], True)
        again = f"1 policy x {args.large_stays:,} stays, pi_b cached: {fits} FQE fits stacked"
        evaluate("again", again, run, ["d3qn-terminal-s0"], True)
    lines = evaluate.section(
        "One policy on a larger cohort",
        f"--part large --large-stays {args.large_stays}",
        {split: len(frame) for split, frame in tables.items()},
    )
    return "\n".join(lines)


def pace_part(args: argparse.Namespace, fqe: FQEConfig) -> str:
    """Issue 20's goals for a user: `run_evaluate` with every default (FQE's too unless
    --fqe-iterations / --fqe-steps say otherwise) and the CLI's torch threads, on `--policies`
    policies x `--stays` stays and on one policy x `--large-stays` stays; each the first evaluate
    of its run (KNN searched)."""
    torch.set_num_threads(os.cpu_count() or 1)  # as `sepsis-rl evaluate` runs (torch's default)
    defaults = fqe == FQEConfig()
    fits = 1 + EvaluateConfig().fqe_refits
    with TimedEvaluates(fqe) as evaluate:
        for stays, policies, seed in ((args.stays, args.policies, 0), (args.large_stays, 1, 1)):
            with tempfile.TemporaryDirectory() as root:
                run = run_with_policies(cohort(stays, seed), policies, Path(root))
                names = [f"d3qn-terminal-s{index}" for index in range(policies)]
                label = (
                    f"{policies} policies x {stays:,} stays: KNN searched, {policies * fits} FQE fits stacked"
                )
                evaluate(f"{stays}", label, run, names, True)
    torch.set_num_threads(1)
    (_, (small, _), _), (_, (large, _), _) = evaluate.measured
    rows = [
        [label, f"{wall:.1f}", f"{cpu:.1f}", f"{fqe_seconds:.1f}"]
        for label, (wall, cpu), fqe_seconds in evaluate.measured
    ]

    def verdict(seconds: float, goal: float) -> str:
        if not defaults:
            return "no verdict (FQE shortened)"
        return "met" if seconds <= goal else f"missed by {seconds - goal:.0f} s"

    return "\n".join(
        [
            "## At a user's pace: evaluate with every default",
            "",
            f"Regenerate: `.venv/bin/python benchmarks/evaluate.py --part pace --stays {args.stays} --policies "
            f"{args.policies} --large-stays {args.large_stays} --fqe-iterations {fqe.n_iterations} --fqe-steps "
            f"{fqe.steps_per_iteration}`",
            "",
            f"`run_evaluate` as `sepsis-rl evaluate` runs it: every default (mixture form, KNN physician with k "
            f"chosen on val, FQE {fqe.n_iterations} x {fqe.steps_per_iteration} steps with "
            f"{EvaluateConfig().fqe_refits} refits per policy, all fits stacked, 1,000 bootstrap resamples, "
            f"report and figures), {os.cpu_count()} torch threads (torch's default, as the CLI), each the first "
            "evaluate of its run.",
            machine_line(threads=os.cpu_count() or 1),
            f"{load_note('at the end')}; CPU s counts this process's threads.",
            "",
            markdown_table(["run_evaluate", "wall s", "CPU s", "of which FQE, wall s"], rows),
            "",
            f"Against issue 20's goals on 2 cores: {args.policies} policies x {args.stays:,} stays in under 3 "
            f"minutes: {small:.0f} s, {verdict(small, 180)}; one policy x {args.large_stays:,} stays in under "
            f"2 minutes: {large:.0f} s, {verdict(large, 120)}.",
            "",
        ]
    )


def paper_scale_part(args: argparse.Namespace, fqe: FQEConfig) -> str:
    """The KNN, the bootstrap, one FQE fit and four run_evaluate calls at the paper's scale."""
    train = trajectory_table(args.train, seed=0, first_stay=0)
    val = trajectory_table(args.val, seed=3, first_stay=2 * 10**6)
    test = trajectory_table(args.test, seed=1, first_stay=10**6)
    train_table, test_table = (
        validate_trajectories(frame, name, ["reward_terminal"])
        for frame, name in ((train, "train"), (test, "test"))
    )
    train_states, test_states = train_table.states(), test_table.states()
    rows = np.arange(len(test))

    paper_knn = KNNBehaviourPolicy(KNNBehaviourConfig(n_neighbors=300))
    knn_seconds, pi_b_all = timed(
        lambda: paper_knn.fit(train_states, train["action"].to_numpy()).action_probabilities(test_states)
    )
    pi_b = pi_b_all[rows, test["action"].to_numpy()]
    layout = StepLayout.from_episode_ids(test["icustayid"].to_numpy())
    rng = np.random.default_rng(2)
    terms = OffPolicyTerms.from_rows(
        layout,
        test["reward_terminal"].to_numpy(),
        rng.uniform(0.01, 1, len(test)),
        pi_b,
        rng.normal(size=len(test)),
        rng.normal(size=len(test)),
    )
    bootstrap_seconds, _ = timed(lambda: bootstrap(lambda counts: wdr(terms, counts), layout.shape[0], 1000))
    train_steps, test_steps = (logged_steps(table, "reward_terminal") for table in (train_table, test_table))
    uniform = ([np.full((len(frame), 25), 1 / 25)] for frame in (train, test))
    fqe_seconds, _ = timed(lambda: fqe_model_terms(train_steps, test_steps, *uniform, [FQEFit(0)], fqe))

    with tempfile.TemporaryDirectory() as root:
        run = run_with_policies({"train": train, "val": val, "test": test}, 3, Path(root))
        first = EvaluateConfig(policies=["d3qn-terminal-s0"], device="cpu", name="first", fqe=fqe)
        evaluate_seconds, _ = timed(lambda: run_evaluate(first, run, quiet=True))
        second = first.model_copy(update={"policies": ["d3qn-terminal-s1"], "name": "second"})
        second_seconds, _ = timed(lambda: run_evaluate(second, run, quiet=True))
        no_refits = first.model_copy(
            update={"policies": ["d3qn-terminal-s2"], "name": "third", "fqe_refits": 0}
        )
        no_refits_seconds, _ = timed(lambda: run_evaluate(no_refits, run, quiet=True))
        again_seconds, _ = timed(
            lambda: run_evaluate(second.model_copy(update={"name": "again"}), run, quiet=True)
        )

    measured = {
        "knn": knn_seconds,
        "bootstrap": bootstrap_seconds,
        "fqe": fqe_seconds,
        "evaluate": evaluate_seconds,
        "second": second_seconds,
        "no_refits": no_refits_seconds,
        "again": again_seconds,
    }
    refits = EvaluateConfig().fqe_refits
    labels = {
        "knn": "KNN physician policy (k = 300): fit on train, pi_b of every test state",
        "bootstrap": f"patient bootstrap of WDR, 1,000 resamples of {layout.shape[0]} test stays",
        "fqe": f"one FQE fit on train ({fqe.n_iterations} iterations x {fqe.steps_per_iteration} steps), read on test",
        "evaluate": f"first run_evaluate, one D3QN policy (k on val, KNN of val, test and train, 1 + {refits} FQE fits, "
        "bootstrap, report)",
        "second": f"second run_evaluate, another D3QN policy on the same run (pi_b cached, 1 + {refits} new FQE fits)",
        "no_refits": "the same for a third policy with fqe_refits = 0 (pi_b cached, 1 new FQE fit)",
        "again": "the second policy again, another report name (pi_b and every FQE fit from the cache)",
    }

    table = markdown_table(
        ["what", "wall s", "CPU s"],
        ([labels[key], f"{wall:.1f}", f"{cpu:.1f}"] for key, (wall, cpu) in measured.items()),
    )
    return "\n".join(
        [
            "## At the paper's scale: the KNN physician, the bootstrap, FQE, run_evaluate",
            "",
            "Regenerate: `.venv/bin/python benchmarks/evaluate.py --part paper-scale --train "
            f"{args.train} --val {args.val} --test {args.test} --fqe-iterations {fqe.n_iterations} "
            f"--fqe-steps {fqe.steps_per_iteration}`",
            "",
            f"Synthetic trajectory tables: {len(train)} train / {len(test)} test transitions "
            f"({train['icustayid'].nunique()} / {layout.shape[0]} stays), {N_STATES} state columns.",
            machine_line(),
            f"{load_note('at the end')}; CPU s counts this process's threads. The KNN query is a brute-force",
            f"search (about {len(test) // 1000}k x {len(train) // 1000}k x {N_STATES} multiply-adds) on every core.",
            "",
            table,
            "",
        ]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=["all", "policies", "large", "pace", "paper-scale"], default="all")
    parser.add_argument("--stays", type=int, default=4_000, help="policies: the cohort's stays")
    parser.add_argument(
        "--large-stays", type=int, default=17_898, help="policies: one policy's cohort, 0: none"
    )
    parser.add_argument("--policies", type=int, default=5, help="policies: how many evaluated together")
    parser.add_argument("--train", type=int, default=200_000, help="paper-scale: train transitions")
    parser.add_argument("--val", type=int, default=25_000, help="paper-scale: val transitions")
    parser.add_argument("--test", type=int, default=50_000, help="paper-scale: test transitions")
    parser.add_argument("--fqe-iterations", type=int, default=FQEConfig().n_iterations)
    parser.add_argument(
        "--fqe-steps", type=int, default=FQEConfig().steps_per_iteration, help="per iteration"
    )
    parser.add_argument("--out", type=Path, default=Path("reports/benchmarks/evaluate.md"))
    args = parser.parse_args()
    fqe = FQEConfig(n_iterations=args.fqe_iterations, steps_per_iteration=args.fqe_steps)
    torch.set_num_threads(1)
    # each part is the section under its heading; a part not run keeps its section of the report
    parts = {
        "policies": policies_part,
        "large": large_part,
        "pace": pace_part,
        "paper-scale": paper_scale_part,
    }
    headings = {
        "policies": "Several policies",
        "large": "One policy",
        "pace": "At a user's pace",
        "paper-scale": "At the paper's scale",
    }
    write_sections(
        args.out,
        "Benchmark: evaluate",
        "evaluate.py",
        headings,
        lambda name: parts[name](args, fqe),
        args.part,
    )


if __name__ == "__main__":
    main()
