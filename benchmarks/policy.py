"""Gradient steps per second of our double DQN against d3rlpy's DoubleDQN like for like, eager and
compiled, with d3qn-ec (our defaults) beside them; and the stacked trainer's cost per step for 1, 5,
10 and 20 seeds. All train on the same 250,000 synthetic transitions (48 features, 25 actions).

    make interop-env   # .venv-interop: d3rlpy 2.8.1 pins its own gymnasium, so it lives apart
    .venv/bin/python benchmarks/policy.py [--rounds 15] [--block-steps 50] [--transitions 250000]
                                          [--d3rlpy-python .venv-interop/bin/python] [--full-run]

Like for like: our d3qn learner configured by LIKE_D3RLPY as d3rlpy's DoubleDQN is (no dueling
head, no batch norm, ReLU, uniform replay, Huber TD loss, a hard target copy every 8,000 steps as
d3rlpy's default `target_update_interval`, no Q penalty, clipping or support filter), the same MLP,
batch, learning rate and Adam. d3rlpy runs in a worker process of its venv (this script with
--d3rlpy-worker), ours in this one; each times its own steps in its own CPU time. d3rlpy's
`compile_graph=True` applies only on CUDA (its `compiled` is False on a CPU device, which the worker
checks and the report says), so d3rlpy's compiled row is what compile_graph does on CUDA minus the
CUDA graph: its `compute_grad` (forward, loss, backward) under torch.compile.

Timing: after one set-up per method (networks, data, memory, the compile), the methods take turns
in blocks of --block-steps steps (sample, gradient step, target and replay updates), --rounds
times, so a burst of load from other users hits all of them alike; a ratio is taken per round and
its median and spread are reported. One torch thread throughout. Prints the report and writes it to
reports/benchmarks/policy.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import torch
from machine import load_note
from synthetic_data import synthetic_transitions

from sepsis_rl.data.views import Transitions
from sepsis_rl.markdown import markdown_table
from sepsis_rl.policy.d3qn import D3QN, D3QNConfig
from sepsis_rl.policy.d3qn_ec import D3QNEC, D3QNECConfig
from sepsis_rl.policy.trainer import GradientLearner, Trainer

N_TRANSITIONS, STATE_DIM, N_ACTIONS, STAY_LENGTH = 250_000, 48, 25, 18
REPORT = Path("reports/benchmarks/policy.md")
INTEROP_PYTHON = Path(__file__).resolve().parents[1] / ".venv-interop/bin/python"
# d3rlpy's DoubleDQN as our config: its defaults where ours differ (learning rate, target interval,
# ReLU, Huber), Table 5's hidden 128 x 2 and batch 32 for both
LIKE_D3RLPY = dict(
    dueling=False,
    batch_norm=False,
    activation="relu",
    replay="uniform",
    td_loss="huber",
    target_update_every=8000,
    reg_lambda=0.0,
    clip_target=False,
    support_threshold=0.0,
    learning_rate=6.25e-5,
    gamma=0.99,
    hidden=128,
    n_hidden=2,
    batch_size=32,
)
# the memory is a per-index lookup during training: fewer k-means clusters only shorten the set-up
D3QN_EC_SETTINGS = dict(n_clusters=10)
SEED_COUNTS = (1, 5, 10, 20)
BlockRun = Callable[[int], float]  # steps -> CPU seconds they took
PHASES = ("drawing the batch", "gradient and Adam step", "replay priorities")


def d3rlpy_double_dqn(d3rlpy, compile_graph: bool = False):
    """d3rlpy's DoubleDQN with LIKE_D3RLPY's network, batch, learning rate, discount and target
    interval (the rest is d3rlpy's: Adam, Huber loss, ReLU MLP without batch norm, uniform draws)."""
    return d3rlpy.algos.DoubleDQNConfig(
        batch_size=LIKE_D3RLPY["batch_size"],
        learning_rate=LIKE_D3RLPY["learning_rate"],
        gamma=LIKE_D3RLPY["gamma"],
        target_update_interval=LIKE_D3RLPY["target_update_every"],
        encoder_factory=d3rlpy.models.VectorEncoderFactory(
            hidden_units=[LIKE_D3RLPY["hidden"]] * LIKE_D3RLPY["n_hidden"], activation="relu"
        ),
        compile_graph=compile_graph,
    ).create(device="cpu:0")


def d3rlpy_dataset(d3rlpy, transitions: Transitions):
    return d3rlpy.dataset.MDPDataset(
        transitions.states,
        transitions.actions,
        transitions.rewards,
        transitions.dones,
        action_space=d3rlpy.ActionSpace.DISCRETE,
    )


def d3rlpy_worker(n_transitions: int) -> None:
    """In .venv-interop: build d3rlpy's eager and compiled DoubleDQN on the benchmark's transitions,
    then answer each stdin line `<eager|compiled> <steps>` with a line `BLOCK <sampling> <updating>`,
    the CPU seconds of drawing the batches and of the updates (lines without it are d3rlpy's own)."""
    import d3rlpy

    dataset = d3rlpy_dataset(d3rlpy, synthetic_transitions(n_transitions, STATE_DIM, STAY_LENGTH))
    algos = {mode: d3rlpy_double_dqn(d3rlpy) for mode in ("eager", "compiled")}
    for algo in algos.values():
        algo.build_with_dataset(dataset)
    # what compile_graph=True does on CUDA, less the CUDA graph, which a CPU has not
    algos["compiled"].impl._compute_grad = torch.compile(algos["compiled"].impl.compute_grad)
    first_step = {}
    for mode, algo in algos.items():
        start = time.perf_counter()
        algo.update(dataset.sample_transition_batch(LIKE_D3RLPY["batch_size"]))
        first_step[mode] = time.perf_counter() - start
    compile_graph_on_cpu = d3rlpy_double_dqn(d3rlpy, compile_graph=True).compiled
    print(f"READY {compile_graph_on_cpu} {first_step['compiled']:.2f}", flush=True)
    for line in sys.stdin:
        mode, steps = line.split()
        sampling = updating = 0.0
        for _ in range(int(steps)):
            start = time.process_time()
            batch = dataset.sample_transition_batch(LIKE_D3RLPY["batch_size"])
            sampled = time.process_time()
            algos[mode].update(batch)
            sampling, updating = sampling + sampled - start, updating + time.process_time() - sampled
        print(f"BLOCK {sampling:.6f} {updating:.6f}", flush=True)


class D3rlpyWorker:
    """The worker process, its blocks timed by itself; `sampling[mode]` keeps each block's share
    spent drawing batches."""

    def __init__(self, python: Path, n_transitions: int):
        self.process = subprocess.Popen(
            [str(python), __file__, "--d3rlpy-worker", "--transitions", str(n_transitions)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        ready = self._answer("READY")
        self.compile_graph_on_cpu, self.first_compiled_step = ready[0] == "True", float(ready[1])
        self.sampling: dict[str, list[float]] = {"eager": [], "compiled": []}

    def run(self, mode: str) -> BlockRun:
        def steps(n: int) -> float:
            self.process.stdin.write(f"{mode} {n}\n")
            self.process.stdin.flush()
            sampling, updating = (float(value) for value in self._answer("BLOCK"))
            self.sampling[mode].append(sampling / (sampling + updating))
            return sampling + updating

        return steps

    def _answer(self, tag: str) -> list[str]:
        """The fields of the worker's next line tagged `tag`."""
        for line in self.process.stdout:
            if line.startswith(tag + " "):
                return line.split()[1:]
        raise SystemExit(f"the d3rlpy worker ended without a {tag} line")

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait()


def trainer_run(
    learner: GradientLearner, transitions: Transitions, phases: dict[str, float] | None = None
) -> tuple[BlockRun, float]:
    """Blocks of the learner's fit loop (sample, gradient step, `_after_step`), and the wall seconds
    of its first step (the compile, where compiled); `phases` sums the CPU seconds of each of PHASES."""
    trainer = Trainer(learner, transitions, N_ACTIONS)
    phase_seconds = phases if phases is not None else dict.fromkeys(PHASES, 0.0)

    def steps(n: int) -> float:
        start = time.process_time()
        for _ in range(n):
            times = [time.process_time()]
            batch, draw = learner._sample()
            times.append(time.process_time())
            feedback = trainer.step(batch)[2]
            times.append(time.process_time())
            learner._after_step(draw, feedback)
            times.append(time.process_time())
            for phase, before, after in zip(PHASES, times, times[1:]):
                phase_seconds[phase] += after - before
        return time.process_time() - start

    start = time.perf_counter()
    steps(1)
    phase_seconds.update(dict.fromkeys(PHASES, 0.0))  # the first step's compile is not a phase of steps
    if learner.config.compile == "on" and not trainer.compiled:
        raise SystemExit(
            f"{learner.algo}: torch.compile failed here, so the compiled rows cannot be measured"
        )
    return steps, time.perf_counter() - start


def interleaved(runs: dict[str, BlockRun], rounds: int, block_steps: int) -> dict[str, list[float]]:
    """CPU seconds per step of every run, per round: the runs take turns block by block."""
    for run in runs.values():
        run(block_steps)  # the first steps' allocations
    seconds: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            seconds[name].append(run(block_steps) / block_steps)
    return seconds


def spread(values: list[float]) -> str:
    """median [lower quartile, upper quartile] (smallest-largest)."""
    lower, median, upper = statistics.quantiles(values, n=4) if len(values) > 1 else values * 3
    return f"{median:.2f} [{lower:.2f}, {upper:.2f}] ({min(values):.2f}-{max(values):.2f})"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rounds", type=int, default=15, help="turns of every method")
    parser.add_argument("--block-steps", type=int, default=50, help="gradient steps per method per turn")
    parser.add_argument(
        "--transitions", type=int, default=N_TRANSITIONS, help="synthetic transitions to train on"
    )
    parser.add_argument("--out", type=Path, default=REPORT, help="the report to write")
    parser.add_argument(
        "--d3rlpy-python",
        type=Path,
        default=INTEROP_PYTHON,
        help="python of a venv with d3rlpy (`make interop-env`); where missing, the d3rlpy rows are left out",
    )
    parser.add_argument(
        "--full-run", action="store_true", help="also time 70,000 steps of d3qn-ec (defaults) end to end"
    )
    parser.add_argument("--d3rlpy-worker", action="store_true", help=argparse.SUPPRESS)  # D3rlpyWorker
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.d3rlpy_worker:
        d3rlpy_worker(args.transitions)
        return
    load_at_start = load_note("at the start")
    transitions = synthetic_transitions(args.transitions, STATE_DIM, STAY_LENGTH)

    like_runs: dict[str, BlockRun] = {}
    like_phases: dict[str, dict[str, float]] = {}  # of ours
    first_steps: dict[str, float] = {}  # of the compiled methods
    worker = D3rlpyWorker(args.d3rlpy_python, args.transitions) if args.d3rlpy_python.exists() else None
    for mode, label in (("off", "eager"), ("on", "compiled")):
        learners = {
            f"ours as DoubleDQN, {label}": D3QN(D3QNConfig(**LIKE_D3RLPY, compile=mode), seeds=[0]),
            f"d3qn-ec (defaults), {label}": D3QNEC(D3QNECConfig(**D3QN_EC_SETTINGS, compile=mode), seeds=[0]),
        }
        for name, learner in learners.items():
            like_phases[name] = dict.fromkeys(PHASES, 0.0)
            like_runs[name], first_step = trainer_run(learner, transitions, like_phases[name])
            if mode == "on":
                first_steps[name] = first_step
        if worker is not None:
            like_runs[f"d3rlpy DoubleDQN, {label}"] = worker.run(label)
    if worker is not None:
        first_steps["d3rlpy DoubleDQN, compiled"] = worker.first_compiled_step
    like_seconds = interleaved(like_runs, args.rounds, args.block_steps)
    if worker is not None:
        worker.close()

    seed_phases = {
        (mode, n_seeds): dict.fromkeys(PHASES, 0.0) for mode in ("on", "off") for n_seeds in SEED_COUNTS
    }
    seed_runs = {
        (mode, n_seeds): trainer_run(
            D3QNEC(D3QNECConfig(**D3QN_EC_SETTINGS, compile=mode), seeds=list(range(n_seeds))),
            transitions,
            seed_phases[mode, n_seeds],
        )[0]
        for mode, n_seeds in seed_phases
    }
    seed_seconds = interleaved(seed_runs, max(args.rounds // 2, 2), args.block_steps)
    full_run = None
    if args.full_run:  # wall clock, set-up, episodic memory and compile included; the default settings
        start = time.perf_counter()
        D3QNEC(D3QNECConfig(checkpoint_every=0), seeds=[0]).fit(transitions)
        full_run = time.perf_counter() - start
    load_at_end = load_note("at the end")

    def ratios(faster: str, slower: str, seconds: dict) -> list[float]:
        return [slow / fast for fast, slow in zip(seconds[faster], seconds[slower])]

    comparisons = []
    if worker is not None:
        for label in ("eager", "compiled"):
            comparisons.append(
                [
                    f"ours as DoubleDQN / d3rlpy DoubleDQN, {label}",
                    spread(ratios(f"ours as DoubleDQN, {label}", f"d3rlpy DoubleDQN, {label}", like_seconds)),
                ]
            )
        comparisons += [
            [
                "ours as DoubleDQN compiled / d3rlpy DoubleDQN eager (d3rlpy's own CPU default)",
                spread(ratios("ours as DoubleDQN, compiled", "d3rlpy DoubleDQN, eager", like_seconds)),
            ],
            *(
                [
                    f"d3qn-ec (defaults) / d3rlpy DoubleDQN, {label}",
                    spread(
                        ratios(f"d3qn-ec (defaults), {label}", f"d3rlpy DoubleDQN, {label}", like_seconds)
                    ),
                ]
                for label in ("eager", "compiled")
            ),
        ]
    one_seed = {mode: seed_seconds[mode, 1] for mode in ("on", "off")}

    seed_lines = {
        label: statistics.linear_regression(
            SEED_COUNTS, [1000 * statistics.median(seed_seconds[mode, n]) for n in SEED_COUNTS]
        )
        for mode, label in (("on", "compiled"), ("off", "eager"))
    }

    def shares(phases: dict[str, float]) -> list[float]:
        return [seconds / sum(phases.values()) for seconds in phases.values()]

    seed_table = [
        [
            label,
            str(n_seeds),
            f"{1000 * statistics.median(seed_seconds[mode, n_seeds]):.2f}",
            spread([many / one for many, one in zip(seed_seconds[mode, n_seeds], one_seed[mode])]),
            f"{n_seeds / statistics.median(seed_seconds[mode, n_seeds]):,.0f}",
            *(f"{share:.0%}" for share in shares(seed_phases[mode, n_seeds])),
        ]
        for mode, label in (("on", "compiled"), ("off", "eager"))
        for n_seeds in SEED_COUNTS
    ]
    lines = [
        "# Policy learning benchmark",
        "",
        f"`.venv/bin/python benchmarks/policy.py {' '.join(sys.argv[1:])}` (after `make interop-env`) on "
        f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, one torch thread; "
        f"{args.transitions:,} synthetic transitions x {STATE_DIM} features, {N_ACTIONS} actions. "
        f"{load_at_start}; {load_at_end}.",
        "Times are CPU seconds of each process (time.process_time), so that other users' load is not",
        f"counted. After each method's set-up, the methods take turns in blocks of {args.block_steps} steps "
        f"(sample, gradient step, target and replay updates), {args.rounds} rounds for the comparison,",
        f"{max(args.rounds // 2, 2)} for the seeds; ratios are taken per round: median [quartiles] (range).",
        "",
        "## Like for like: our double DQN against d3rlpy's DoubleDQN",
        "",
        "Ours as DoubleDQN: `D3QNConfig(" + ", ".join(f"{k}={v!r}" for k, v in LIKE_D3RLPY.items()) + ")`;",
        "d3rlpy 2.8.1's `DoubleDQNConfig` with the same hidden units, batch, learning rate, discount and "
        "`target_update_interval` (its Adam, Huber loss, ReLU MLP and uniform draws are its defaults).",
        'Compiled, ours: the gradient step as one torch.compile\'d graph (`compile = "on"`; the default from '
        "10,000 steps on).",
        "Compiled, d3rlpy: "
        + (
            "its `compile_graph=True` does nothing on a CPU device (d3rlpy's `compiled` is "
            f"`{worker.compile_graph_on_cpu}` here: it compiles only with CUDA), so the row is its "
            "`compute_grad` (forward, loss, backward) under torch.compile, as compile_graph wraps it on "
            "CUDA, without the CUDA graph."
            if worker is not None
            else f"not measured: no d3rlpy python at {args.d3rlpy_python} (`make interop-env`)."
        ),
        f"d3qn-ec (defaults): our default learner (dueling, batch norm, prioritised replay, soft target, "
        f"the memory term), its k-means memory at {D3QN_EC_SETTINGS['n_clusters']} clusters (a lookup "
        "per step at any k: only the set-up is shorter).",
        "",
        markdown_table(
            ["method", "ms per step (median)", "steps per CPU second", "first step, wall s"],
            (
                [
                    name,
                    f"{1000 * statistics.median(seconds):.2f}",
                    f"{1 / statistics.median(seconds):,.0f}",
                    f"{first_steps[name]:.1f}" if name in first_steps else "",
                ]
                for name, seconds in like_seconds.items()
            ),
            align="lrrr",
        ),
        "",
        "First step of a compiled method: the compile, with inductor's on-disk kernel cache as earlier "
        "runs on this machine left it.",
        "",
        markdown_table(
            ["speed ratio (steps per second)", "median [quartiles] (range)"], comparisons, align="lr"
        )
        if comparisons
        else "",
        "",
        *(
            [
                "d3rlpy's share of its step spent drawing the batch (`sample_transition_batch`, Python per "
                "transition): "
                + ", ".join(
                    f"{label} {statistics.median(shares):.0%}" for label, shares in worker.sampling.items()
                )
                + ".",
                "",
            ]
            if worker is not None
            else []
        ),
        "Our steps' CPU time by phase:",
        "",
        markdown_table(
            ["method", *PHASES],
            ([name, *(f"{share:.0%}" for share in shares(phases))] for name, phases in like_phases.items()),
            align="l" + "r" * len(PHASES),
        ),
        "",
        "## Stacked seeds: the trainer's cost per step",
        "",
        "d3qn-ec (defaults as above), S seeds stacked in one vectorised model; time per step against one "
        "seed's, per round.",
        "A least-squares line through the four medians, ms per step = fixed + per seed x S: "
        + "; ".join(
            f"{label} {fixed:.2f} + {per_seed:.2f} x S (so 10 seeds cost {(fixed + 10 * per_seed) / (fixed + per_seed):.1f}x "
            f"one, {10 * per_seed / (fixed + 10 * per_seed):.0%} of their step growing with the seeds)"
            for label, (per_seed, fixed) in seed_lines.items()
        )
        + ". What grows with S is the gradient and Adam step (the shares below): the stacked networks'",
        "forward and backward passes and Adam's update, each S times one seed's work.",
        "",
        markdown_table(
            ["step", "seeds", "ms per step", "time / one seed's", "seed-steps per CPU second"]
            + [f"share: {phase}" for phase in PHASES],
            seed_table,
            align="lrrrr" + "r" * len(PHASES),
        ),
        "",
        markdown_table(
            ["measurement", "value"],
            [
                [
                    "70,000 steps of one d3qn-ec seed compiled, at the median rate, CPU time (extrapolated)",
                    f"{70_000 * statistics.median(one_seed['on']) / 60:.2f} min",
                ],
                [
                    "70,000 steps of 10 stacked d3qn-ec seeds compiled, at the median rate (extrapolated)",
                    f"{70_000 * statistics.median(seed_seconds['on', 10]) / 60:.2f} min",
                ],
                *(
                    [
                        [
                            "70,000 steps of d3qn-ec (defaults: compiled), wall clock end to end, set-up included",
                            f"{full_run / 60:.2f} min",
                        ]
                    ]
                    if full_run
                    else []
                ),
            ],
            align="lr",
        ),
    ]
    text = "\n".join(lines) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
