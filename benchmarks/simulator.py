"""Benchmark: how long the simulator takes for the paper's cohort and for a closed-loop rollout.

    .venv/bin/python benchmarks/simulator.py [--patients 17898] [--rollout-patients 5000]

Measures, in one run: generating the 17,898-stay cohort (the physician's loop), the reference
rollouts, and a closed-loop rollout under a learned-policy stand-in (a fixed linear Q over the
fitted transform's states, so the time is the simulator's: charting, aggregating and transforming
every 4 hours, not a network's). That closed loop twice more, side by side: with the states kept
window by window (`LatestInputs`, what `rollout` does) and rebuilt from the whole chart so far at
every window (`latest_inputs`, the former path, reachable only here), which must treat alike.
Writes reports/benchmarks/simulator.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
from machine import load_note

from pipelines.run.artifacts import write_text
from sepsis_rl.actions import bins_of
from sepsis_rl.cohort.simulator import ClosedLoop, LatestInputs, generate_cohort, latest_inputs, rollout
from sepsis_rl.features.aggregation import aggregate_to_steps
from sepsis_rl.features.transform import CohortTransform, TransformConfig
from sepsis_rl.markdown import markdown_table


class LinearQPolicy:
    """A learned-policy stand-in: Q = states @ W with fixed random W (greedy = argmax)."""

    n_actions = 25

    def __init__(self, state_dim: int, seed: int = 0) -> None:
        self.weights = (
            np.random.default_rng(seed).normal(0.0, 1.0, (state_dim, self.n_actions)).astype(np.float32)
        )

    def q_values(self, states: np.ndarray) -> np.ndarray:
        return states @ self.weights

    def action_probabilities(self, states: np.ndarray, temperature: float = 1.0) -> np.ndarray:
        q = self.q_values(states) / temperature
        q = np.exp(q - q.max(axis=1, keepdims=True))
        return q / q.sum(axis=1, keepdims=True)

    def greedy_action(self, states: np.ndarray) -> np.ndarray:
        return self.q_values(states).argmax(axis=1).astype(np.int64)


def greedy_loop(policy, n_patients: int, seed: int, transform, kept: bool) -> np.ndarray:
    """The closed loop under `policy`'s greedy action, its states kept window by window or rebuilt
    from the whole chart at every window; each stay's in-hospital death."""
    loop, inputs = ClosedLoop(n_patients, seed), LatestInputs(transform, transform.state_columns)
    while not loop.finished:
        view = loop.view()
        states = (
            inputs(view) if kept else latest_inputs(view.history(), transform, transform.state_columns)[1]
        )
        iv_bin, vaso_bin = bins_of(policy.greedy_action(states))
        loop.treat(transform.iv_bin_median[iv_bin], transform.vaso_bin_median[vaso_bin])
    return loop.died_in_hosp


def timed(function, *args, **kwargs):
    started = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description="simulator timings")
    parser.add_argument("--patients", type=int, default=17898)
    parser.add_argument("--rollout-patients", type=int, default=5000)
    parser.add_argument("--out", type=Path, default=Path("reports/benchmarks/simulator.md"))
    arguments = parser.parse_args()

    cohort, generate_seconds = timed(generate_cohort, arguments.patients, 0)
    steps = aggregate_to_steps(cohort)
    transform = CohortTransform.fit(steps, steps["icustayid"].unique(), TransformConfig())
    rows = [("generate_cohort (physician, hourly table)", arguments.patients, generate_seconds, len(cohort))]
    for name in ("physician", "no-treatment", "random", "oracle"):
        _, seconds = timed(rollout, name, arguments.rollout_patients, 1)
        rows.append((f"rollout {name}", arguments.rollout_patients, seconds, None))
    policy = LinearQPolicy(len(transform.state_columns))
    _, seconds = timed(rollout, policy, arguments.rollout_patients, 1, transform)
    rows.append(
        ("rollout learned policy (closed loop via transform)", arguments.rollout_patients, seconds, None)
    )
    died = {}
    for kept, what in (
        (True, "states kept window by window"),
        (False, "states rebuilt from the whole chart"),
    ):
        died[kept], seconds = timed(greedy_loop, policy, arguments.rollout_patients, 1, transform, kept)
        rows.append((f"learned policy's loop, {what}", arguments.rollout_patients, seconds, None))
    if not np.array_equal(died[True], died[False]):
        raise SystemExit("the two ways of building the states treated the patients differently")

    table = markdown_table(
        ["what", "patients", "seconds", "patients / s"],
        (
            [what, f"{patients:,}", f"{seconds:.1f}", f"{patients / seconds:,.0f}"]
            for what, patients, seconds, _ in rows
        ),
    )
    ratio = rows[-3][2] / rows[1][2]
    speed_up = rows[-1][2] / rows[-2][2]
    text = "\n".join(
        [
            "# Simulator benchmark\n",
            "Regenerate: `.venv/bin/python benchmarks/simulator.py "
            f"--patients {arguments.patients} --rollout-patients {arguments.rollout_patients}`.\n",
            f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"{load_note('when it finished')}; the ratio within the run is the robust number.\n",
            table,
            "",
            f"Hourly rows generated: {rows[0][3]:,}. Closed loop under a learned policy / physician rollout "
            f"(same patients): {ratio:.1f}x. States kept window by window against rebuilt from the whole "
            f"chart at every window: {speed_up:.1f}x faster, the same deaths patient by patient (checked "
            "in the run).\n",
        ]
    )
    write_text(arguments.out, text)
    print(table)


if __name__ == "__main__":
    main()
