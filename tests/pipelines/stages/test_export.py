"""`export`: the trajectory table as transitions in d3rlpy's, numpy's and CSV layouts."""

import numpy as np
import pandas as pd
import pytest

from pipelines.run.artifacts import RunFolder
from pipelines.stages.config import ExportConfig, PreprocessConfig
from pipelines.stages.export import run_export
from pipelines.stages.preprocess import run_preprocess
from pipelines.stages.status import stage_runs
from sepsis_rl.data.schema import state_columns
from sepsis_rl.errors import UserInputError
from tests.features.cohort_fixture import hourly_cohort


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("export")
    hourly_cohort(12, hours=20, seed=3).to_parquet(folder / "cohort.parquet")
    run = RunFolder(folder / "run")
    config = PreprocessConfig(
        input=folder / "cohort.parquet", train_fraction=0.75, val_fraction=0.0, test_fraction=0.25
    )
    run_preprocess(config, run, quiet=True)
    return run


def export(run, tmp_path, name, **settings):
    out = tmp_path / name
    summary = run_export(ExportConfig(out=out, **settings), run, quiet=True)
    return out, summary


def test_npz_holds_the_tables_transitions(run, tmp_path):
    out, summary = export(run, tmp_path, "train.npz", reward="hand")
    table = pd.read_parquet(run.split("train"))
    states = table[state_columns(table.columns)].to_numpy(np.float32)
    data = np.load(out)
    np.testing.assert_array_equal(data["observations"], states)
    np.testing.assert_array_equal(data["actions"], table["action"])
    np.testing.assert_array_equal(data["rewards"], table["reward_hand"].astype(np.float32))
    np.testing.assert_array_equal(data["terminals"], table["done"])
    assert not data["timeouts"].any() and data["terminals"].sum() == table["icustayid"].nunique()
    inside = ~table["done"].to_numpy()
    np.testing.assert_array_equal(data["next_observations"][inside], states[1:][inside[:-1]])
    assert list(data["state_columns"]) == state_columns(table.columns)
    assert summary["transitions"] == len(table)
    recorded = stage_runs(run)[-1]
    assert (recorded.stage, recorded.outputs, recorded.stale) == ("export", [str(out)], None)


def test_csv_is_the_same_transitions_as_npz(run, tmp_path):
    npz, _ = export(run, tmp_path, "test.npz", split="test")
    csv, _ = export(run, tmp_path, "test.csv", split="test")
    data, table = np.load(npz), pd.read_csv(csv)
    np.testing.assert_allclose(table[list(data["state_columns"])].to_numpy(), data["observations"], rtol=1e-6)
    np.testing.assert_array_equal(table["reward"], data["rewards"])
    np.testing.assert_array_equal(table["terminal"], data["terminals"])
    assert table["step"].iloc[0] == 0 and not table["timeout"].any()


def test_d3rlpy_file_has_one_episode_per_stay_in_d3rlpys_layout(run, tmp_path):
    """Read back the way d3rlpy.dataset.io.load reads it (without d3rlpy): keys, shapes, dtypes."""
    h5py = pytest.importorskip("h5py")
    out, _ = export(run, tmp_path, "train.h5")
    data = np.load(export(run, tmp_path, "train.npz")[0])
    with h5py.File(out, "r") as h5:
        keys = [key.decode("utf-8") for key in h5["columns"][()]]
        assert keys == ["observations", "actions", "rewards", "terminated"]
        episodes = int(h5["num_episodes"][()])
        assert episodes == data["terminals"].sum() and h5["version"][()] == b"2.1"
        observations = np.concatenate([h5[f"observations_{i}"][()] for i in range(episodes)])
        actions = np.concatenate([h5[f"actions_{i}"][()] for i in range(episodes)])
        rewards = np.concatenate([h5[f"rewards_{i}"][()] for i in range(episodes)])
        assert all(bool(h5[f"terminated_{i}"][()]) for i in range(episodes))
    np.testing.assert_array_equal(observations, data["observations"])
    assert actions.shape == (len(data["actions"]), 1) and np.issubdtype(actions.dtype, np.integer)
    np.testing.assert_array_equal(actions[:, 0], data["actions"])
    np.testing.assert_array_equal(rewards[:, 0], data["rewards"])
    lengths = [len(h5py.File(out, "r")[f"actions_{i}"]) for i in range(episodes)]
    assert lengths == np.diff(np.append(0, np.flatnonzero(data["terminals"]) + 1)).tolist()


def test_errors_name_what_to_run_or_pass(run, tmp_path):
    with pytest.raises(
        UserInputError,
        match="--reward preference: no train table has column reward_preference; run `sepsis-rl relabel",
    ):
        export(run, tmp_path, "x.npz", reward="preference")
    with pytest.raises(UserInputError, match=r"--out .*x.parquet: unknown suffix '.parquet'; pass --format"):
        export(run, tmp_path, "x.parquet")
    with pytest.raises(UserInputError, match="not found; run `sepsis-rl preprocess"):
        export(RunFolder(tmp_path / "empty"), tmp_path, "x.npz")


@pytest.mark.interop
def test_d3rlpy_loads_the_file_and_trains_discrete_cql(run, tmp_path):
    """Needs the interop extra (d3rlpy 2.x): it pins gymnasium 1.0, so `make test-interop` runs this in
    .venv-interop (part of `make test`); skipped where d3rlpy is not installed."""
    d3rlpy = pytest.importorskip("d3rlpy")
    out, _ = export(run, tmp_path, "train.h5", reward="hand")
    with open(out, "rb") as handle:
        dataset = d3rlpy.dataset.ReplayBuffer.load(handle, d3rlpy.dataset.InfiniteBuffer())
    table = pd.read_parquet(run.split("train"))
    assert dataset.transition_count == len(table) and len(dataset.episodes) == table["icustayid"].nunique()
    cql = d3rlpy.algos.DiscreteCQLConfig(batch_size=32).create(device="cpu:0")
    cql.fit(
        dataset,
        n_steps=20,
        n_steps_per_epoch=10,
        show_progress=False,
        logger_adapter=d3rlpy.logging.NoopAdapterFactory(),  # no d3rlpy_logs/ in the working folder
    )
    actions = cql.predict(dataset.episodes[0].observations)
    assert actions.shape == (len(dataset.episodes[0].observations),) and actions.max() < 25
