"""Gradient steps per second of d3qn-ec and cql training, eager and compiled, for the trainer of the
working tree against the trainer of a baseline commit, side by side in one run.

    nice -n 10 .venv/bin/python benchmarks/trainer_step.py [--steps 1500] [--repeats 5] [--blocks 30]
                                                           [--seeds 3] [--baseline COMMIT]

The baseline is the package's `sepsis_rl/policy/` at BASELINE (the trainer with its hand-written
Adam on torch internals), written by `git show` into a temporary package and imported beside
today's; nothing of it is kept in the repository. Both fit the same synthetic transitions with the
same settings and seeds. Each repeat measures old and new one after the other for every
(algorithm, compile) pair, so a burst of load from other users of the machine hits both; the ratio
new / old is taken per repeat, and its median and range are reported. Rates are steps per second
of the process's CPU time from the first point of the training curve (after the set-up and the
compile) to the last. The step alone is timed too, old and new alternating in blocks of
BLOCK_STEPS steps in one process (a finer interleaving, so the ratio's spread is smaller); the
old one is driven by its own internals, the new one by `Trainer.step`. One torch thread. Writes
reports/benchmarks/trainer.md.
"""

from __future__ import annotations

import argparse
import importlib
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import torch
from synthetic_data import synthetic_transitions

import sepsis_rl.policy.registry
from sepsis_rl.data.views import Transitions
from sepsis_rl.markdown import markdown_table
from sepsis_rl.policy.trainer import Trainer

BASELINE = "6dd1ad5"  # the last commit before the trainer was split into policy, trainer and compiled step
N_TRANSITIONS, STATE_DIM, N_ACTIONS, STAY_LENGTH = 20_000, 48, 25, 18
ALGORITHMS = ("d3qn-ec", "cql")
# d3qn-ec's memory is a per-index lookup during training: fewer clusters only shorten the set-up
SETTINGS = {"d3qn-ec": {"n_clusters": 50}, "cql": {}}
AGREEMENT_STEPS = 300
BLOCK_STEPS = 100
REPORT = Path("reports/benchmarks/trainer.md")


def baseline_package(commit: str, folder: Path) -> ModuleType:
    """`sepsis_rl/policy/` at `commit` as the package `baseline_policy` (its own imports redirected)."""
    package = folder / "baseline_policy"
    package.mkdir()
    names = subprocess.run(
        ["git", "ls-tree", "--name-only", f"{commit}:sepsis_rl/policy/"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    for name in (name for name in names if name.endswith(".py")):
        source = subprocess.run(
            ["git", "show", f"{commit}:sepsis_rl/policy/{name}"], capture_output=True, text=True, check=True
        ).stdout
        (package / name).write_text(re.sub(r"\bsepsis_rl\.policy\b", "baseline_policy", source))
    sys.path.insert(0, str(folder))
    return importlib.import_module("baseline_policy")


def timed_fit(cls, transitions: Transitions, steps: int, seeds: list[int], compile: str) -> float:
    """Gradient steps per CPU second of `fit`, from the first point of the training curve to the last."""
    marks: list[float] = []
    config = cls.config_class(
        steps=steps + 100, log_every=100, checkpoint_every=0, compile=compile, **SETTINGS[cls.algo]
    )
    learner = cls(config, seeds=seeds).fit(
        transitions, N_ACTIONS, progress=lambda done, total, **metrics: marks.append(time.process_time())
    )
    if compile == "on" and not learner.compiled_:
        raise SystemExit(f"{cls.algo}: torch.compile failed here, so the compiled rows cannot be measured")
    return steps / (marks[-1] - marks[0])


def old_steps(cls, transitions: Transitions, seeds: list[int], compile: str):
    """n steps (sample, gradient step, priorities) of the baseline's trainer, through its internals."""
    learner = cls(cls.config_class(steps=1, compile="off", **SETTINGS[cls.algo]), seeds=seeds)
    learner.fit(transitions, N_ACTIONS)
    for module in learner._training_modules().values():
        module.train()
    step = learner._compiled_step() if compile == "on" else learner._eager_step

    def run(n: int) -> None:
        for _ in range(n):
            batch, draw = learner._sample()
            learner._after_step(draw, step(batch)[2])

    return run


def new_steps(cls, transitions: Transitions, seeds: list[int], compile: str):
    """n steps (sample, gradient step, priorities) of today's trainer."""
    learner = cls(cls.config_class(compile=compile, **SETTINGS[cls.algo]), seeds=seeds)
    trainer = Trainer(learner, transitions, N_ACTIONS)

    def run(n: int) -> None:
        for _ in range(n):
            batch, draw = learner._sample()
            learner._after_step(draw, trainer.step(batch)[2])

    return run


def block_times(runs: dict, blocks: int) -> dict[str, list[float]]:
    """CPU seconds per block of BLOCK_STEPS steps, the runs alternating block by block."""
    for run in runs.values():
        run(20)  # the compile, and the first steps' allocations
    times = {name: [] for name in runs}
    for _ in range(blocks):
        for name, run in runs.items():
            start = time.process_time()
            run(BLOCK_STEPS)
            times[name].append(time.process_time() - start)
    return times


def trained_weights(cls, transitions: Transitions, seeds: list[int], compile: str) -> dict[str, torch.Tensor]:
    config = cls.config_class(
        steps=AGREEMENT_STEPS, log_every=100, checkpoint_every=0, compile=compile, **SETTINGS[cls.algo]
    )
    return cls(config, seeds=seeds).fit(transitions, N_ACTIONS).weights()


def largest_difference(first: dict[str, torch.Tensor], second: dict[str, torch.Tensor]) -> float:
    return max(float((first[name] - second[name]).abs().max()) for name in first)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=1500, help="gradient steps per measurement")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved old/new measurements per row")
    parser.add_argument("--blocks", type=int, default=30, help="alternating blocks of the step alone")
    parser.add_argument("--seeds", type=int, default=3, help="stacked seeds (train-policy --seeds 0,1,2)")
    parser.add_argument("--baseline", default=BASELINE, help="the commit whose trainer is the old one")
    parser.add_argument("--out", type=Path, default=REPORT, help="the report to write")
    args = parser.parse_args()
    torch.set_num_threads(1)
    transitions, seeds = synthetic_transitions(N_TRANSITIONS, STATE_DIM, STAY_LENGTH), list(range(args.seeds))
    with tempfile.TemporaryDirectory() as folder:
        baseline = baseline_package(args.baseline, Path(folder))
        implementations = {"old": baseline.ALGORITHMS, "new": sepsis_rl.policy.registry.ALGORITHMS}
        rows = [(algo, compile) for algo in ALGORITHMS for compile in ("off", "on")]
        rates = {(impl, *row): [] for impl in implementations for row in rows}
        for _ in range(args.repeats):
            for algo, compile in rows:
                for impl, registry in implementations.items():
                    rates[impl, algo, compile].append(
                        timed_fit(registry[algo], transitions, args.steps, seeds, compile)
                    )
        step_times = {
            row: block_times(
                {
                    "old": old_steps(baseline.ALGORITHMS[row[0]], transitions, seeds, row[1]),
                    "new": new_steps(
                        sepsis_rl.policy.registry.ALGORITHMS[row[0]], transitions, seeds, row[1]
                    ),
                },
                args.blocks,
            )
            for row in rows
        }
        torch.compiler.reset()
        weights = {
            (impl, *row): trained_weights(registry[row[0]], transitions, seeds, row[1])
            for impl, registry in implementations.items()
            for row in rows
        }

    lines = [
        "# Trainer step benchmark: the split trainer against the baseline",
        "",
        f"`{' '.join(['nice -n 10 .venv/bin/python benchmarks/trainer_step.py', *sys.argv[1:]])}`",
        "",
        f"On {platform.machine()}, torch {torch.__version__}, one torch thread; {N_TRANSITIONS:,} synthetic "
        f"transitions x {STATE_DIM} features, {N_ACTIONS} actions, {len(seeds)} stacked seeds, the "
        f"algorithms' default networks and batch; old: `sepsis_rl/policy/` at {args.baseline}, new: the "
        f"working tree. {args.repeats} repeat(s) of {args.steps:,} steps, old and new side by side in each.",
        "Rates are gradient steps per second of the process's CPU time (the machine is shared); the ratio",
        "new / old is taken within each repeat: median [smallest, largest].",
        "",
    ]
    table = []
    for algo, compile in rows:
        old, new = rates["old", algo, compile], rates["new", algo, compile]
        ratios = [n / o for n, o in zip(new, old)]
        table.append(
            [algo, "compiled" if compile == "on" else "eager", f"{statistics.median(old):,.0f}"]
            + [f"{statistics.median(new):,.0f}"]
            + [f"{statistics.median(ratios):.3f} [{min(ratios):.3f}, {max(ratios):.3f}]"]
        )
    lines.append(
        markdown_table(["algorithm", "step", "old steps/s", "new steps/s", "new / old"], table, align="llrrr")
    )
    lines += [
        "",
        f"The step alone: {args.blocks} blocks of {BLOCK_STEPS} steps each, old and new alternating in one "
        "process; milliseconds of CPU time per step (median) and the speed ratio new / old per pair of",
        "blocks: median [lower quartile, upper quartile].",
        "",
    ]
    table = []
    for algo, compile in rows:
        times = step_times[algo, compile]
        ratios = [old / new for old, new in zip(times["old"], times["new"])]
        lower, median, upper = statistics.quantiles(ratios, n=4)
        table.append(
            [algo, "compiled" if compile == "on" else "eager"]
            + [f"{1000 * statistics.median(times[which]) / BLOCK_STEPS:.2f}" for which in ("old", "new")]
            + [f"{median:.3f} [{lower:.3f}, {upper:.3f}]"]
        )
    lines.append(
        markdown_table(["algorithm", "step", "old ms/step", "new ms/step", "new / old"], table, align="llrrr")
    )
    lines += [
        "",
        f"Agreement: the largest |weight difference| after {AGREEMENT_STEPS} steps from the same seeds "
        "(0: bit for bit). The last column is the scale of float rounding here: the old trainer's two",
        "paths (the same maths) against each other.",
        "",
        markdown_table(
            ["algorithm", "new eager - old eager", "new compiled - old compiled", "old compiled - old eager"],
            (
                [algo]
                + [
                    f"{largest_difference(weights[first, algo, one], weights[second, algo, other]):.3g}"
                    for (first, one), (second, other) in (
                        (("new", "off"), ("old", "off")),
                        (("new", "on"), ("old", "on")),
                        (("old", "on"), ("old", "off")),
                    )
                ]
                for algo in ALGORITHMS
            ),
            align="lrrr",
        ),
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
