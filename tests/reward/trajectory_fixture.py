"""A small trajectory table in the design's format (what preprocess writes), for the reward stages."""

import numpy as np
import pandas as pd

from pipelines.run.artifacts import RunFolder, write_parquet


def trajectory_table(n_stays: int, seed: int, first_id: int = 0) -> pd.DataFrame:
    """Stays of 3..8 steps; a stay dies when its action at step 1 is below 8 (about a third do)."""
    rng = np.random.default_rng(seed)
    rows = []
    for stay in range(first_id, first_id + n_stays):
        length = int(rng.integers(3, 9))
        actions = rng.integers(0, 25, length)
        died = bool(actions[1] < 8)
        for step in range(length):
            last = step == length - 1
            terminal = (-15.0 if died else 15.0) if last else 0.0
            rows.append(
                {
                    "icustayid": stay,
                    "step": step,
                    "s_HR": rng.normal(),
                    "s_MeanBP": rng.normal(),
                    "s_lactate": rng.normal() + died,
                    "action": int(actions[step]),
                    "reward_terminal": terminal,
                    "reward_hand": terminal + rng.normal(0, 0.5) * (not last),
                    "done": last,
                    "died": died,
                }
            )
    frame = pd.DataFrame(rows)
    frame[["s_HR", "s_MeanBP", "s_lactate"]] = frame[["s_HR", "s_MeanBP", "s_lactate"]].astype(np.float32)
    return frame


def write_trajectory_run(root, n_train=300, n_val=100, n_test=60) -> RunFolder:
    run = RunFolder(root)
    for index, (name, n_stays) in enumerate([("train", n_train), ("val", n_val), ("test", n_test)]):
        write_parquet(run.split(name), trajectory_table(n_stays, seed=index, first_id=10_000 * index))
    return run
