"""Benchmark of the reward core at the paper's scale (~14k training stays of up to 18 steps, 47 state
features, 25 actions): training steps per second of the preference transformer and of RRD, and
relabelling throughput (eq. 11, one causal pass per trajectory) against a naive recomputation of
every prefix tau_1:t with the same model, as a ratio measured in this one run.

    .venv/bin/python benchmarks/reward.py                 # a few minutes
    .venv/bin/python benchmarks/reward.py --train-steps 30000   # time the full default training

Writes reports/benchmarks/reward.md. Speed does not depend on what the data mean, so the stays are
random (lengths uniform in 2..18, 15% die).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from sepsis_rl.markdown import markdown_table
from sepsis_rl.reward.batch import TrajectoryBatch
from sepsis_rl.reward.config import PreferenceConfig, RRDConfig
from sepsis_rl.reward.preference import INFERENCE_CHUNK, PreferenceRewardModel
from sepsis_rl.reward.rrd import RRDRewardModel
from sepsis_rl.reward.training import in_chunks

REPORT = Path("reports/benchmarks/reward.md")
N_ACTIONS, STATE_DIM, MAX_LENGTH = 25, 47, 18


def paper_scale_batch(n_stays: int, rng: np.random.Generator) -> tuple[TrajectoryBatch, np.ndarray]:
    lengths = rng.integers(2, MAX_LENGTH + 1, n_stays)
    mask = np.arange(MAX_LENGTH)[None, :] < lengths[:, None]
    states = (rng.normal(size=(n_stays, MAX_LENGTH, STATE_DIM)) * mask[..., None]).astype(np.float32)
    actions = rng.integers(0, N_ACTIONS, (n_stays, MAX_LENGTH)) * mask
    returns = np.where(rng.random(n_stays) < 0.15, -15.0, 15.0)
    return TrajectoryBatch(states, actions, lengths), returns


def seconds(work) -> float:
    started = time.perf_counter()
    work()
    return time.perf_counter() - started


@torch.no_grad()
def naive_relabel(model: PreferenceRewardModel, batch: TrajectoryBatch, returns: np.ndarray) -> np.ndarray:
    """The same eq. 11, recomputing each prefix tau_1:t from scratch (batched over the stays that
    reach step t) and keeping only its last step's output."""
    network = model.network_.eval()
    labels = model.labels(returns)
    rewards = np.zeros(batch.mask.shape)
    for t in range(1, batch.max_length + 1):
        reaching = np.flatnonzero(batch.lengths >= t)
        for rows in in_chunks(len(reaching), INFERENCE_CHUNK):
            chosen = reaching[rows]
            states = torch.as_tensor(batch.states[chosen, :t], device=model.device)
            actions = torch.as_tensor(batch.actions[chosen, :t], device=model.device)
            probabilities = torch.softmax(network(states, actions)[:, -1], dim=-1).cpu().numpy()
            rewards[chosen, t - 1] = returns[chosen] * probabilities[np.arange(len(chosen)), labels[chosen]]
    return rewards


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stays", type=int, default=14_000, help="training stays (paper: ~14k)")
    parser.add_argument("--train-steps", type=int, default=300, help="training steps timed per model")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=REPORT, help="the report to write")
    arguments = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(arguments.seed)
    batch, returns = paper_scale_batch(arguments.stays, rng)
    transitions = int(batch.lengths.sum())
    steps = arguments.train_steps

    preference = PreferenceRewardModel(
        PreferenceConfig(steps=steps, eval_every=steps, seed=arguments.seed),
        N_ACTIONS,
        device=arguments.device,
    )
    # warm-up: torch's one-off start-up in a fresh process (about a second) is not a cost per step
    PreferenceRewardModel(PreferenceConfig(steps=2), N_ACTIONS, device=arguments.device).fit(
        batch.subset(np.arange(64)), returns[:64]
    )
    preference_seconds = seconds(lambda: preference.fit(batch, returns))
    rrd = RRDRewardModel(
        RRDConfig(steps=steps, eval_every=steps, seed=arguments.seed),
        N_ACTIONS,
        unbiased=True,
        device=arguments.device,
    )
    rrd_seconds = seconds(lambda: rrd.fit(batch, returns))

    preference.relabel(batch.subset(np.arange(8)), returns[:8])  # warm-up
    one_pass = {}
    relabel_seconds = seconds(lambda: one_pass.setdefault("rewards", preference.relabel(batch, returns)))
    naive = {}
    naive_seconds = seconds(lambda: naive.setdefault("rewards", naive_relabel(preference, batch, returns)))
    largest_difference = float(np.abs(one_pass["rewards"] - naive["rewards"])[batch.mask].max())
    rrd_predict_seconds = seconds(lambda: rrd.predict(batch))

    preference_rate, rrd_rate = steps / preference_seconds, steps / rrd_seconds
    rows = [
        ("preference transformer: training steps / s (batch 32 stays)", f"{preference_rate:.1f}"),
        ("  -> 30,000 steps (Table 5), minutes", f"{30_000 / preference_rate / 60:.1f}"),
        ("RRD-unbiased: training steps / s (batch 32 stays, K = min(64, T))", f"{rrd_rate:.1f}"),
        ("relabel, one causal pass: transitions / s", f"{transitions / relabel_seconds:,.0f}"),
        ("relabel, naive per-prefix recomputation: transitions / s", f"{transitions / naive_seconds:,.0f}"),
        ("speed-up of one pass over per-prefix recomputation", f"{naive_seconds / relabel_seconds:.1f}x"),
        ("largest absolute difference, one pass vs per-prefix rewards", f"{largest_difference:.1e}"),
        ("RRD predict: transitions / s", f"{transitions / rrd_predict_seconds:,.0f}"),
    ]
    table = markdown_table(["measure", "value"], rows)
    report = f"""# Reward core benchmark

Command: `.venv/bin/python benchmarks/reward.py --stays {arguments.stays} --train-steps {steps} --device {arguments.device}`

{arguments.stays:,} random stays of 2..{MAX_LENGTH} steps ({transitions:,} transitions), {STATE_DIM} state
features, {N_ACTIONS} actions; each model timed for {steps} training steps without validation (after a
2-step warm-up fit); one torch thread on {platform.processor() or platform.machine()} ({torch.__version__});
1-minute load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores when it finished.

{table}

Where the load average above exceeds the core count, other jobs shared the machine and the numbers
are pessimistic. The 30,000-step time is extrapolated from the timed
steps (`--train-steps 30000` times it in full).
"""
    arguments.out.parent.mkdir(parents=True, exist_ok=True)
    arguments.out.write_text(report)
    print(table)
    print(f"written: {arguments.out}")


if __name__ == "__main__":
    main()
