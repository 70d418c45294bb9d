"""Stage `export`: one split's trajectory table as transitions for other tools (d3rlpy, numpy, a
spreadsheet), with the reward column of `--reward`.

- `d3rlpy` (`.h5`): the HDF5 file d3rlpy 2.x reads with `ReplayBuffer.load(f, InfiniteBuffer())`
  (its dataset format 2.1: per stay `observations_<i>` [T, D], `actions_<i>` [T, 1],
  `rewards_<i>` [T, 1], `terminated_<i>`), written with h5py alone: d3rlpy itself (the `interop`
  extra) pins gymnasium 1.0, older than the maze extra's, so it need not be installed here.
- `npz`: `observations` [N, D], `actions`, `rewards`, `terminals`, `timeouts`, `next_observations`,
  `episode_ids` (the stay ids) and `state_columns`.
- `csv`: one row per transition: `episode_id`, `step`, the state columns, `action`, `reward`,
  `terminal`, `timeout`.

The export is recorded in the run's manifest (so `status` shows it stale when its table changes).
Every stay ends with its outcome (the +-15 of the terminal reward), so `terminals` is the table's
`done` and `timeouts` are all false; the transitions are those `train-policy` learns from
(`transitions_from_table`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipelines.run.artifacts import RunFolder, record_stage, write_table
from pipelines.stages.config import ExportConfig
from sepsis_rl.data.schema import reward_column
from sepsis_rl.data.table import read_trajectories
from sepsis_rl.data.views import Transitions, transitions_from_table
from sepsis_rl.errors import UserInputError
from sepsis_rl.files import atomic_path

D3RLPY_DATASET_VERSION = "2.1"  # d3rlpy.dataset.io.DATASET_VERSION of d3rlpy 2.x


def run_export(config: ExportConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    """Read the split's table, build its transitions, write them in the chosen format."""
    export_format = config.resolved_format
    path = trajectory_table(run, config.split, config.reward)
    table = read_trajectories(path, [reward_column(config.reward)])
    transitions = transitions_from_table(table, config.reward)
    writer = {"d3rlpy": write_d3rlpy, "npz": write_npz, "csv": write_csv}[export_format]
    writer(config.out, transitions, table.state_columns, table.frame["step"].to_numpy())
    record_stage(run, "export", config, None, inputs=[path], outputs=[config.out])
    return {
        "transitions": len(transitions),
        "stays": int(transitions.dones.sum()),
        "read": f"{path} ({reward_column(config.reward)})",
        "written": f"{config.out} ({export_format})",
    }


def trajectory_table(run: RunFolder, split: str, reward: str) -> Path:
    """The split's table that holds the reward's column: the relabelled one for a learned reward,
    else the preprocessed one (terminal, hand)."""
    column = reward_column(reward)
    table = run.table_with_column(split, column)
    if table is not None:
        return table
    run.require(run.split(split), "preprocess")
    raise UserInputError(
        f"--reward {reward}: no {split} table has column {column}; "
        f"run `sepsis-rl relabel --run {run.root}` first"
    )


def write_d3rlpy(out: Path, transitions: Transitions, state_columns: list[str], steps: np.ndarray) -> None:
    """d3rlpy's `dump` layout of one `Episode` per stay, for `ReplayBuffer.load`."""
    try:
        import h5py
    except ModuleNotFoundError:
        raise UserInputError("--format d3rlpy: needs h5py (pip install h5py, or the interop extra)") from None
    starts, ends = _stay_bounds(transitions)
    with atomic_path(out) as temporary, h5py.File(temporary, "w") as h5:
        h5.create_dataset("columns", data=["observations", "actions", "rewards", "terminated"])
        h5.create_dataset("num_episodes", data=len(starts))
        for i, (start, end) in enumerate(zip(starts, ends)):
            h5.create_dataset(f"observations_{i}", data=transitions.states[start:end])
            h5.create_dataset(f"actions_{i}", data=transitions.actions[start:end, None].astype(np.int32))
            h5.create_dataset(f"rewards_{i}", data=transitions.rewards[start:end, None])
            h5.create_dataset(f"terminated_{i}", data=bool(transitions.dones[end - 1]))
        h5.create_dataset("version", data=D3RLPY_DATASET_VERSION)


def write_npz(out: Path, transitions: Transitions, state_columns: list[str], steps: np.ndarray) -> None:
    with atomic_path(out) as temporary, open(temporary, "wb") as handle:
        np.savez_compressed(
            handle,
            observations=transitions.states,
            actions=transitions.actions,
            rewards=transitions.rewards,
            terminals=transitions.dones.astype(bool),
            timeouts=np.zeros(len(transitions), dtype=bool),
            next_observations=transitions.next_states,
            episode_ids=transitions.episode_ids,
            state_columns=np.array(state_columns),
        )


def write_csv(out: Path, transitions: Transitions, state_columns: list[str], steps: np.ndarray) -> None:
    table = pd.DataFrame(transitions.states, columns=state_columns)
    table.insert(0, "episode_id", transitions.episode_ids)
    table.insert(1, "step", steps)
    table["action"] = transitions.actions
    table["reward"] = transitions.rewards
    table["terminal"] = transitions.dones.astype(bool)
    table["timeout"] = False
    write_table(out, table)


def _stay_bounds(transitions: Transitions) -> tuple[np.ndarray, np.ndarray]:
    ends = np.flatnonzero(transitions.dones) + 1
    return np.append(0, ends[:-1]), ends
