"""Gradient steps per second of d3qn and d3qn-ec, compiled and eager, beside a plain PyTorch
double-DQN loop and, where installed in a separate virtualenv, d3rlpy's DoubleDQN, on the same
250,000 transitions (48 features, 25 actions), network width (128) and batch (32); and 10
vectorised seeds against one.

    .venv/bin/python benchmarks/policy.py [--steps 3000] [--transitions 250000] [--d3rlpy-python PYTHON]
                                          [--full-run]   # also times the full 70,000 steps of d3qn-ec

Prints a table and writes it to reports/benchmarks/policy.md. One torch thread throughout. Rates are
per second of the process's CPU time, so that other jobs on the machine do not count.
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from synthetic_data import synthetic_transitions
from torch import nn

from sepsis_rl.data.views import Transitions
from sepsis_rl.markdown import markdown_table
from sepsis_rl.policy.d3qn import D3QN
from sepsis_rl.policy.d3qn_ec import D3QNEC, episodic_memory_values

N_TRANSITIONS, STATE_DIM, N_ACTIONS, HIDDEN, BATCH, STAY_LENGTH = 250_000, 48, 25, 128, 32, 18
REPORT = Path("reports/benchmarks/policy.md")

D3RLPY_SCRIPT = """
import sys, time, numpy as np, torch, d3rlpy
torch.set_num_threads(1)
n, dim, actions, steps, repeats = 250_000, 48, 25, int(sys.argv[1]), int(sys.argv[2])
rng = np.random.default_rng(0)
terminals = (np.arange(n) % 18 == 17).astype(np.float32)
dataset = d3rlpy.dataset.MDPDataset(
    rng.normal(size=(n, dim)).astype(np.float32), rng.integers(0, actions, n),
    (terminals * rng.choice([-15.0, 15.0], n)).astype(np.float32), terminals,
    action_space=d3rlpy.ActionSpace.DISCRETE)
encoder = d3rlpy.models.VectorEncoderFactory(hidden_units=[128, 128])
rates = []
for _ in range(repeats):
    algo = d3rlpy.algos.DoubleDQNConfig(batch_size=32, learning_rate=1e-4, gamma=0.99,
                                        encoder_factory=encoder, target_update_interval=1000).create(device="cpu:0")
    algo.build_with_dataset(dataset)
    start = time.process_time()
    for _ in range(steps):
        algo.update(dataset.sample_transition_batch(32))
    rates.append(steps / (time.process_time() - start))
print("RATES", " ".join(f"{rate:.3f}" for rate in rates))
"""


def plain_double_dqn(transitions: Transitions, steps: int) -> float:
    """The textbook loop: MLP, uniform batches, double-DQN target, Adam, hard target copy."""
    torch.manual_seed(0)
    network = nn.Sequential(
        nn.Linear(STATE_DIM, HIDDEN),
        nn.ReLU(),
        nn.Linear(HIDDEN, HIDDEN),
        nn.ReLU(),
        nn.Linear(HIDDEN, N_ACTIONS),
    )
    target = copy.deepcopy(network)
    optimiser = torch.optim.Adam(network.parameters(), lr=1e-4)
    states, next_states = torch.from_numpy(transitions.states), torch.from_numpy(transitions.next_states)
    actions, rewards = torch.from_numpy(transitions.actions), torch.from_numpy(transitions.rewards)
    dones = torch.from_numpy(transitions.dones)
    start = time.process_time()
    for step in range(steps):
        index = torch.randint(0, len(transitions), (BATCH,))
        with torch.no_grad():
            next_action = network(next_states[index]).argmax(1, keepdim=True)
            y = (
                rewards[index]
                + 0.99 * (1 - dones[index]) * target(next_states[index]).gather(1, next_action)[:, 0]
            )
        q = network(states[index]).gather(1, actions[index][:, None])[:, 0]
        loss = (y - q).pow(2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        if step % 1000 == 0:
            target.load_state_dict(network.state_dict())
    return steps / (time.process_time() - start)


def timed_fit(cls, transitions: Transitions, steps: int, seeds: list[int], compile: str) -> float:
    """Gradient steps per CPU second of `fit`, timing only the steps: from the first point of the
    training curve (step 100, after the set-up, the episodic memory and the compile) to the last, with
    the default logging."""
    marks: list[float] = []
    config = cls.config_class(steps=steps + 100, log_every=100, checkpoint_every=0, compile=compile)
    learner = cls(config, seeds=seeds)
    learner.fit(transitions, progress=lambda done, total, **metrics: marks.append(time.process_time()))
    if compile == "on" and not learner.compiled_:
        raise SystemExit(f"{cls.algo}: torch.compile failed here, so the compiled rows cannot be measured")
    return steps / (marks[-1] - marks[0])


def compile_seconds(transitions: Transitions) -> float:
    """Wall seconds a one-step compiled fit takes beyond a one-step eager fit: the compile."""
    seconds = {}
    for mode in ("off", "on"):
        start = time.perf_counter()
        D3QNEC(D3QNEC.config_class(steps=1, checkpoint_every=0, compile=mode), seeds=[0]).fit(transitions)
        seconds[mode] = time.perf_counter() - start
    return seconds["on"] - seconds["off"]


def cold_compile_seconds(n_transitions: int) -> float:
    """The compile on a fresh machine: in a new process whose inductor kernel cache is empty."""
    with tempfile.TemporaryDirectory() as cache:
        output = subprocess.run(
            [sys.executable, __file__, "--compile-seconds", "--transitions", str(n_transitions)],
            capture_output=True,
            text=True,
            check=True,
            env={**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache},
        ).stdout
    return float(output.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=3000, help="gradient steps per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="measurements per method (median reported)")
    parser.add_argument(
        "--transitions", type=int, default=N_TRANSITIONS, help="synthetic transitions to train on"
    )
    parser.add_argument("--out", type=Path, default=REPORT, help="the report to write")
    parser.add_argument(
        "--d3rlpy-python", default=None, help="python of a venv with d3rlpy 2.8.1 + torch 2.13"
    )
    parser.add_argument(
        "--full-run", action="store_true", help="also time 70,000 steps of d3qn-ec end to end"
    )
    parser.add_argument(
        "--compile-seconds", action="store_true", help=argparse.SUPPRESS
    )  # cold_compile_seconds
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.compile_seconds:
        print(compile_seconds(synthetic_transitions(args.transitions, STATE_DIM, STAY_LENGTH)))
        return
    load_at_start = os.getloadavg()
    transitions = synthetic_transitions(args.transitions, STATE_DIM, STAY_LENGTH)
    methods = {
        "plain PyTorch double DQN": None,
        "d3qn, eager": (D3QN, "off"),
        "d3qn, compiled": (D3QN, "on"),
        "d3qn-ec, eager": (D3QNEC, "off"),
        "d3qn-ec, compiled": (D3QNEC, "on"),
    }
    rates: dict[str, list[float]] = {name: [] for name in methods}
    d3rlpy_rates: list[float] = []
    for _ in range(args.repeats):  # interleaved, so a burst of load from other users hits every method
        for name, method in methods.items():
            if method is None:
                rates[name].append(plain_double_dqn(transitions, args.steps))
            else:
                cls, mode = method
                rates[name].append(timed_fit(cls, transitions, args.steps, [0], mode))
        if args.d3rlpy_python:
            output = subprocess.run(
                [args.d3rlpy_python, "-c", D3RLPY_SCRIPT, str(args.steps), "1"],
                capture_output=True,
                text=True,
                check=True,
            ).stdout
            rates_line = [line for line in output.splitlines() if line.startswith("RATES ")][-1]
            d3rlpy_rates += [float(value) for value in rates_line.split()[1:]]
    if d3rlpy_rates:
        rates["d3rlpy 2.8.1 DoubleDQN"] = d3rlpy_rates
    medians = {name: statistics.median(values) for name, values in rates.items()}
    cold_compile, warm_compile = cold_compile_seconds(args.transitions), compile_seconds(transitions)

    start = time.process_time()
    config = D3QNEC.config_class()
    episodic_memory_values(
        transitions, config.gamma, config.key_dim, config.n_neighbors, config.memory_seed, N_ACTIONS
    )
    memory_seconds = time.process_time() - start
    seed_steps = max(args.steps // 3, 200)
    seed_rates = {
        (mode, n_seeds): statistics.median(
            timed_fit(D3QNEC, transitions, seed_steps, list(range(n_seeds)), mode)
            for _ in range(args.repeats)
        )
        for mode in ("on", "off")
        for n_seeds in (1, 10)
    }
    full_run = None
    if args.full_run:  # wall clock, set-up, episodic memory and compile included; the default settings
        start = time.perf_counter()
        D3QNEC(D3QNEC.config_class(checkpoint_every=0), seeds=[0]).fit(transitions)
        full_run = time.perf_counter() - start

    reference = medians.get("d3rlpy 2.8.1 DoubleDQN", medians["plain PyTorch double DQN"])
    reference_name = "d3rlpy" if "d3rlpy 2.8.1 DoubleDQN" in medians else "plain loop"
    lines = [
        "# Policy learning benchmark",
        "",
        f"`.venv/bin/python benchmarks/policy.py {' '.join(sys.argv[1:])}` on {platform.machine()}, "
        f"torch {torch.__version__}, one torch thread, {args.transitions:,} transitions x {STATE_DIM} features, "
        f"{N_ACTIONS} actions, hidden {HIDDEN}, batch {BATCH}; median of {args.repeats} interleaved runs of "
        f"{args.steps:,} steps.",
        f"Measured on {os.cpu_count()} cores; where other jobs share them (the load average below), absolute",
        "numbers are pessimistic and noisy; the ratios, measured side by side in one run, are what to read.",
        "Rates are gradient steps per second of CPU time of the process (time.process_time), so that the",
        "other users' load on the cores is not counted; the end-to-end 70,000-step run is wall clock.",
        "Compiled: the gradient step as one torch.compile'd graph, the default from 10,000 steps on",
        '(`compile = "auto"`); eager: `compile = "off"`, the default below 10,000 steps.',
        f"Load average of the machine (1, 5, 15 min): {', '.join(f'{v:.2f}' for v in load_at_start)} at the start, "
        f"{', '.join(f'{v:.2f}' for v in os.getloadavg())} at the end.",
        "",
        markdown_table(
            ["method", "gradient steps per CPU second", f"ratio to {reference_name}"],
            ([name, f"{rate:,.0f}", f"{rate / reference:.2f}"] for name, rate in medians.items()),
            align="lrr",
        ),
        "",
        markdown_table(
            ["measurement", "value"],
            [
                ["d3qn-ec episodic memory build (k-NN, once per fit), CPU time", f"{memory_seconds:.1f} s"],
                [
                    "torch.compile of the d3qn-ec step, once per fit, in a new process with an empty kernel cache",
                    f"{cold_compile:.1f} s",
                ],
                ["the same with the kernels cached on disk by earlier fits", f"{warm_compile:.1f} s"],
                [
                    "70,000 steps of d3qn-ec compiled, at the median rate, CPU time (extrapolated)",
                    f"{70_000 / medians['d3qn-ec, compiled'] / 60:.2f} min",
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
                *(
                    [
                        f"d3qn-ec {label}, {n_seeds} seed{'s' * (n_seeds > 1)} ({seed_steps:,} steps)",
                        f"{seed_rates[mode, n_seeds]:,.0f} steps per CPU s",
                    ]
                    for mode, label in (("on", "compiled"), ("off", "eager"))
                    for n_seeds in (1, 10)
                ),
                *(
                    [
                        f"time of 10 vectorised seeds / time of 1 seed, {label}",
                        f"{seed_rates[mode, 1] / seed_rates[mode, 10]:.2f}x",
                    ]
                    for mode, label in (("on", "compiled"), ("off", "eager"))
                ),
                [
                    "time of 10 vectorised compiled seeds / time of 1 eager seed",
                    f"{seed_rates['off', 1] / seed_rates['on', 10]:.2f}x",
                ],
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
