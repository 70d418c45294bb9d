"""Benchmark of the reward core at the paper's scale (~14k training stays of up to 18 steps, 47 state
features, 25 actions): training steps per second of the preference transformer and of RRD, and
relabelling throughput (eq. 11, one causal pass per trajectory) against a naive recomputation of
every prefix tau_1:t with the same model, as a ratio measured in this one run. Then fit-reward's
preference fit before and after: `sepsis_rl/reward/preference.py` at BASELINE against the working
tree, each fitted as the stage fits it (validation every 500 steps), with the val log-loss each
keeps and, as the scale of seed noise, the baseline's with another seed.

    .venv/bin/sepsis-rl preprocess --run runs/reward-bench --patients 17898
    .venv/bin/python benchmarks/reward.py --run runs/reward-bench    # about 10 minutes on 2 cores
    .venv/bin/python benchmarks/reward.py --train-steps 30000 --fit-steps 30000   # the full training

Writes reports/benchmarks/reward.md. Speed does not depend on what the data mean, so the throughput
rows use random stays (lengths uniform in 2..18, 15% die); the before/after fits use the run's
train and val splits where --run is given (their log-loss means something), else random ones.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np
import torch

from sepsis_rl.data.episodic import episodic_column, episodic_return, training_return
from sepsis_rl.data.table import read_trajectories
from sepsis_rl.data.views import trajectory_batch
from sepsis_rl.markdown import markdown_table
from sepsis_rl.reward.batch import TrajectoryBatch
from sepsis_rl.reward.config import PreferenceConfig, RRDConfig
from sepsis_rl.reward.preference import INFERENCE_CHUNK, PreferenceRewardModel
from sepsis_rl.reward.rrd import RRDRewardModel
from sepsis_rl.reward.training import in_chunks

sys.path.insert(0, str(Path(__file__).parent))
from machine import load_note  # noqa: E402

REPORT = Path("reports/benchmarks/reward.md")
N_ACTIONS, STATE_DIM, MAX_LENGTH = 25, 47, 18
BASELINE = "18a31ac"  # the preference model before its dropout took uniform draws
PAPER_STEPS = 30_000


def paper_scale_batch(n_stays: int, rng: np.random.Generator) -> tuple[TrajectoryBatch, np.ndarray]:
    lengths = rng.integers(2, MAX_LENGTH + 1, n_stays)
    mask = np.arange(MAX_LENGTH)[None, :] < lengths[:, None]
    states = (rng.normal(size=(n_stays, MAX_LENGTH, STATE_DIM)) * mask[..., None]).astype(np.float32)
    actions = rng.integers(0, N_ACTIONS, (n_stays, MAX_LENGTH)) * mask
    returns = np.where(rng.random(n_stays) < 0.15, -15.0, 15.0)
    return TrajectoryBatch(states, actions, lengths), returns


def baseline_preference(commit: str, folder: Path) -> ModuleType:
    """`sepsis_rl/reward/preference.py` at `commit`, imported as the module `baseline_preference`."""
    path = folder / "baseline_preference.py"
    path.write_text(
        subprocess.run(
            ["git", "show", f"{commit}:sepsis_rl/reward/preference.py"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    )
    spec = importlib.util.spec_from_file_location("baseline_preference", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def fit_splits(
    run: Path | None, n_stays: int, rng: np.random.Generator
) -> tuple[TrajectoryBatch, np.ndarray, TrajectoryBatch, np.ndarray]:
    """Train and val (batch, R_ep) as fit-reward reads them from the run, else random stays (val: 1/7)."""
    if run is None:
        train, train_return = paper_scale_batch(n_stays, rng)
        val, val_return = paper_scale_batch(max(n_stays // 7, 8), rng)
        return train, train_return, val, val_return
    column = [episodic_column("terminal")]
    train_table, val_table = (
        read_trajectories(run / "data" / f"{split}.parquet", column) for split in ("train", "val")
    )
    return (
        trajectory_batch(train_table),
        training_return(train_table.frame, "terminal", 0.0, 0),
        trajectory_batch(val_table),
        episodic_return(val_table.frame, "terminal"),
    )


def timed_fit(model_class, seed: int, steps: int, splits) -> dict[str, float]:
    """One preference fit as fit-reward runs it: CPU and wall seconds, the val log-loss it keeps."""
    train, train_return, val, val_return = splits
    model = model_class(PreferenceConfig(steps=steps, seed=seed), N_ACTIONS)
    cpu, wall = time.process_time(), time.perf_counter()
    model.fit(train, train_return, val=(val, val_return))
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    kept = next(row for row in model.history_ if row["step"] == model.best_step_)
    return {"cpu": cpu, "wall": wall, "steps": model.history_[-1]["step"], **kept}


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
    parser.add_argument("--fit-steps", type=int, default=3_000, help="steps of each before/after fit")
    parser.add_argument("--run", type=Path, help="a preprocessed run whose train and val the fits use")
    parser.add_argument(
        "--baseline", default=BASELINE, help="the commit whose preference model is the old one"
    )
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
    throughput_load = load_note("after these rows")

    splits = fit_splits(arguments.run, arguments.stays, rng)
    with tempfile.TemporaryDirectory() as folder:
        old = baseline_preference(arguments.baseline, Path(folder)).PreferenceRewardModel
        fits = {
            "old": timed_fit(old, arguments.seed, arguments.fit_steps, splits),
            "new": timed_fit(PreferenceRewardModel, arguments.seed, arguments.fit_steps, splits),
            "old, another seed": timed_fit(old, arguments.seed + 1, arguments.fit_steps, splits),
        }
    fit_rows = [
        (
            name,
            f"{fit['steps']:,}",
            f"{1000 * fit['cpu'] / fit['steps']:.2f}",
            f"{1000 * fit['wall'] / fit['steps']:.2f}",
            f"{PAPER_STEPS * fit['cpu'] / fit['steps'] / 60:.1f}",
            f"{fit['step']:,}",
            f"{fit['val_log_loss']:.4f}",
        )
        for name, fit in fits.items()
    ]
    fit_table = markdown_table(
        [
            "preference model",
            "steps run",
            "CPU ms / step",
            "wall ms / step",
            f"-> {PAPER_STEPS:,} steps, CPU minutes",
            "step kept",
            "val log-loss kept",
        ],
        fit_rows,
    )
    fit_data = (
        f"the train and val splits of `{arguments.run}` ({splits[0].n_trajectories:,} and "
        f"{splits[2].n_trajectories:,} stays)"
        if arguments.run is not None
        else f"random stays ({splits[0].n_trajectories:,} train, {splits[2].n_trajectories:,} val)"
    )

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
    run_option = f" --run {arguments.run}" if arguments.run is not None else ""
    report = f"""# Reward core benchmark

Command: `.venv/bin/python benchmarks/reward.py --stays {arguments.stays} --train-steps {steps} --fit-steps {arguments.fit_steps}{run_option} --device {arguments.device}`

{arguments.stays:,} random stays of 2..{MAX_LENGTH} steps ({transitions:,} transitions), {STATE_DIM} state
features, {N_ACTIONS} actions; each model timed for {steps} training steps without validation (after a
2-step warm-up fit); one torch thread on {platform.processor() or platform.machine()} ({torch.__version__}),
{os.cpu_count()} cores; {throughput_load}.

{table}

The 30,000-step time is extrapolated from the timed steps (`--train-steps 30000` times it in full).

## fit-reward's preference fit, before and after

Old: `sepsis_rl/reward/preference.py` at {arguments.baseline}; new: the working tree. Each fits
{arguments.fit_steps:,} steps as fit-reward does (validation every 500 steps, early stopping, the
kept weights those of the best val log-loss) on {fit_data}, one after another in this process, one
torch thread. Per-step times include the validations; the 30,000-step minutes are CPU time per
step times 30,000, what the fit takes with a core to itself. "old, another seed" is the spread a
seed alone gives the kept val log-loss.

{fit_table}

{load_note("when it finished")}.
"""
    arguments.out.parent.mkdir(parents=True, exist_ok=True)
    arguments.out.write_text(report)
    print(table)
    print(fit_table)
    print(f"written: {arguments.out}")


if __name__ == "__main__":
    main()
