"""Benchmark of `sepsis-rl evaluate` at the paper's scale (~200k train / ~25k val / ~50k test transitions).

Synthetic arrays shaped like the design's trajectory table (45 state columns, stays of 1..18
four-hour steps, 25 actions that depend on the state). Times, in one run: the KNN physician
policy (k = 300, fit + probabilities of every test state), the 1,000-resample patient bootstrap of
WDR, one FQE fit, the whole first `run_evaluate` of one saved D3QN policy (k chosen on val, KNN of
val, test and train, FQE and its refits, bootstrap, figures, report), a second `run_evaluate` of
another policy on the same run (pi_b from the run's cache; its FQE fits are new), the same without
refits (a third policy), and a re-evaluation of the second policy under another report name (every
FQE fit from the cache). Prints a table and writes reports/benchmarks/evaluate.md (or --out).

    .venv/bin/python benchmarks/evaluate.py [--train 200000] [--val 25000] [--test 50000]
        [--fqe-iterations 24] [--fqe-steps 300]
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from machine import load_note

from pipelines.run.artifacts import RunFolder, write_text
from pipelines.stages.config import EvaluateConfig
from pipelines.stages.evaluate import run_evaluate
from sepsis_rl.data.table import validate_trajectories
from sepsis_rl.data.views import StepLayout, logged_steps, transitions_from_table
from sepsis_rl.evaluation.behaviour import KNNBehaviourPolicy
from sepsis_rl.evaluation.bootstrap import bootstrap
from sepsis_rl.evaluation.config import FQEConfig, KNNBehaviourConfig
from sepsis_rl.evaluation.estimators import OffPolicyTerms, wdr
from sepsis_rl.evaluation.off_policy import fqe_model_terms
from sepsis_rl.markdown import markdown_table
from sepsis_rl.policy.d3qn import D3QN, D3QNConfig

N_STATES = 45


def trajectory_table(n_transitions: int, seed: int, first_stay: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, 19, size=n_transitions // 9)
    lengths = lengths[np.cumsum(lengths) <= n_transitions]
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", type=int, default=200_000, help="train transitions")
    parser.add_argument("--val", type=int, default=25_000, help="val transitions")
    parser.add_argument("--test", type=int, default=50_000, help="test transitions")
    parser.add_argument("--fqe-iterations", type=int, default=FQEConfig().n_iterations)
    parser.add_argument(
        "--fqe-steps", type=int, default=FQEConfig().steps_per_iteration, help="per iteration"
    )
    parser.add_argument("--out", type=Path, default=Path("reports/benchmarks/evaluate.md"))
    args = parser.parse_args()
    fqe = FQEConfig(n_iterations=args.fqe_iterations, steps_per_iteration=args.fqe_steps)
    torch.set_num_threads(1)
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
    uniform = (np.full((len(frame), 25), 1 / 25) for frame in (train, test))
    fqe_seconds, _ = timed(lambda: fqe_model_terms(train_steps, test_steps, *uniform, fqe))

    with tempfile.TemporaryDirectory() as root:
        run = RunFolder(Path(root))
        run.data.mkdir(parents=True)
        train.to_parquet(run.split("train"))
        val.to_parquet(run.split("val"))
        test.to_parquet(run.split("test"))
        learner = D3QN(D3QNConfig(steps=200, checkpoint_every=0), seeds=(0, 1, 2))
        learner.fit(transitions_from_table(train_table, "terminal"))
        for policy in learner.split():
            policy.save(run.policies / f"d3qn-terminal-s{policy.seed}")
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
    text = "\n".join(
        [
            "# Benchmark: evaluate",
            "",
            f"Regenerate: `.venv/bin/python benchmarks/evaluate.py --train {args.train} --val {args.val} "
            f"--test {args.test} --fqe-iterations {fqe.n_iterations} --fqe-steps {fqe.steps_per_iteration}`",
            "",
            f"Synthetic trajectory tables: {len(train)} train / {len(test)} test transitions "
            f"({train['icustayid'].nunique()} / {layout.shape[0]} stays), {N_STATES} state columns.",
            f"Machine: {platform.processor() or platform.machine()}, torch threads 1, Python {sys.version.split()[0]}.",
            f"{load_note('at the end')}; CPU s counts this process's threads. The KNN query is a brute-force",
            f"search (about {len(test) // 1000}k x {len(train) // 1000}k x {N_STATES} multiply-adds) on every core.",
            "",
            table,
            "",
        ]
    )
    print(text)
    write_text(args.out, text)


if __name__ == "__main__":
    main()
