"""`status`: stages from the manifest, staleness by input hashes (direct and upstream), the next command."""

import json
import os
import shutil
import subprocess

import pytest

from pipelines.run.artifacts import RunFolder, record_stage
from pipelines.stages.config import StatusConfig
from pipelines.stages.status import next_command, run_status, stage_runs
from sepsis_rl.errors import UserInputError


def write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


@pytest.fixture()
def chain(tmp_path):
    """preprocess -> fit-reward -> relabel -> train-policy, recorded as the stages record them."""
    run = RunFolder(tmp_path / "run")
    cohort = write(tmp_path / "cohort.csv", "icustayid\n1\n")
    train = write(run.split("train"), "steps v1")
    record_stage(run, "preprocess", {"input": str(cohort), "format": "hourly"}, 0, [cohort], [train])
    model = write(run.reward / "preference" / "model.pt", "weights")
    record_stage(run, "fit-reward", {"method": "preference"}, 0, [train], [run.reward / "preference"])
    relabelled = write(run.split("train", relabelled=True), "relabelled")
    record_stage(run, "relabel", {"device": "auto"}, None, [train, model], [relabelled])
    policy = run.policies / "d3qn-ec-preference-s0"
    write(policy / "weights.pt", "policy")
    config = {"algo": "d3qn-ec", "reward": "preference", "seeds": [0, 1], "name": None}
    record_stage(run, "train-policy", config, 0, [relabelled], [policy])
    return run, cohort, train


def test_a_current_run_lists_its_stages_and_the_next_one(chain):
    run, _, _ = chain
    runs = stage_runs(run)
    assert [entry.stage for entry in runs] == ["preprocess", "fit-reward", "relabel", "train-policy"]
    assert all(entry.stale is None for entry in runs)
    assert runs[3].settings == {"algo": "d3qn-ec", "reward": "preference", "seeds": [0, 1]}
    assert next_command(run, runs) == f"sepsis-rl evaluate --run {run.root}"
    text = run_status(StatusConfig(), run)
    assert "train-policy  algo=d3qn-ec reward=preference seeds=0,1" in text
    assert sum(line.endswith("  current") for line in text.splitlines()) == 4


def test_a_changed_input_makes_its_readers_stale_and_theirs_upstream_stale(chain):
    """preprocess ran again and wrote another train split: fit-reward and relabel read it (stale),
    train-policy read relabel's output (stale upstream); the next command reruns fit-reward."""
    run, cohort, train = chain
    train.write_text("steps v2")
    record_stage(run, "preprocess", {"input": str(cohort), "format": "hourly"}, 0, [cohort], [train])
    runs = {entry.stage: entry for entry in stage_runs(run)}
    assert runs["preprocess"].stale is None  # the latest preprocess, its input unchanged
    assert runs["fit-reward"].stale == f"{train} changed since it ran" and not runs["fit-reward"].upstream
    assert runs["relabel"].stale == f"{train} changed since it ran"
    assert runs["train-policy"].upstream and "relabel" in runs["train-policy"].stale
    command = next_command(run, stage_runs(run))
    assert command.startswith(f"sepsis-rl fit-reward --run {run.root} --method preference  (rerun:")


def test_rerunning_with_identical_output_is_not_stale(chain):
    """Same seed, same bytes: a rerun of preprocess leaves its readers current (hashes, not times)."""
    run, cohort, train = chain
    record_stage(run, "preprocess", {"input": str(cohort), "format": "hourly"}, 0, [cohort], [train])
    assert all(entry.stale is None for entry in stage_runs(run))


def test_a_gone_input_is_stale(chain):
    run, cohort, _ = chain
    cohort.unlink()
    runs = stage_runs(run)
    assert runs[0].stale == f"{cohort} is gone"
    assert next_command(run, runs).startswith(
        f"sepsis-rl preprocess --run {run.root} --input {cohort} --format hourly"
    )


def test_an_empty_folder_starts_with_preprocess_and_a_broken_manifest_is_an_error(tmp_path):
    run = RunFolder(tmp_path / "run")
    assert next_command(run, stage_runs(run)) == f"sepsis-rl preprocess --run {run.root}"
    write(run.manifest, "{not json")
    with pytest.raises(UserInputError, match="manifest.json: not a run manifest"):
        stage_runs(run)


def test_cli_prints_the_status(chain):
    from typer.testing import CliRunner

    from cli.main import app

    run, _, _ = chain
    result = CliRunner().invoke(app, ["status", "--run", str(run.root)], terminal_width=200)
    assert result.exit_code == 0, result.output
    assert "next: sepsis-rl evaluate" in result.output


def test_the_command_holding_the_lock_is_shown_while_it_lives(chain):
    run, _, _ = chain
    holder = {"pid": os.getpid(), "command": "sepsis-rl train-policy --run x", "started_at": "t0"}
    write(run.lock_file, json.dumps(holder))
    assert f"running now: `sepsis-rl train-policy --run x` (pid {os.getpid()}, since t0)" in run_status(
        StatusConfig(), run
    )
    gone = subprocess.Popen(["true"])
    gone.wait()  # a process that has exited: its lock file is a leftover
    write(run.lock_file, json.dumps({**holder, "pid": gone.pid}))
    assert "running now" not in run_status(StatusConfig(), run)


def test_paths_are_stored_relative_to_the_run_folder(chain):
    run, cohort, _ = chain
    entries = json.loads(run.manifest.read_text())["stages"]
    assert entries[1]["inputs"].keys() == {"data/train.parquet"} and entries[1]["outputs"] == [
        "reward/preference"
    ]
    assert list(entries[0]["inputs"]) == [str(cohort)]  # outside the run: absolute


def test_a_copied_run_reports_its_own_state_from_any_directory(tmp_path, monkeypatch):
    """Stages run with a relative --run; the copy, read from elsewhere, is current, and a change to
    the copy's data makes the copy's readers stale, not the original's."""
    from typer.testing import CliRunner

    from cli.main import app
    from tests.features.cohort_fixture import hourly_cohort

    monkeypatch.chdir(tmp_path)
    hourly_cohort(20, seed=0).to_csv("cohort.csv", index=False)
    runner = CliRunner()
    for command in (
        ["preprocess", "--input", "cohort.csv", "--run", "runs/small", "--quiet"],
        ["train-policy", "--run", "runs/small", "--algo", "d3qn", "--reward", "terminal"]
        + ["--steps", "10", "--compile", "off", "--quiet"],
    ):
        result = runner.invoke(app, command)
        assert result.exit_code == 0, result.output
    copy = tmp_path / "elsewhere" / "two"
    shutil.copytree(tmp_path / "runs" / "small", copy)
    (tmp_path / "another").mkdir()
    monkeypatch.chdir(tmp_path / "another")

    def status(root):
        runs = stage_runs(RunFolder(root))
        assert [entry.stage for entry in runs] == ["preprocess", "train-policy"]
        return {entry.stage: entry.stale for entry in runs}

    assert status(copy) == {"preprocess": None, "train-policy": None}
    (copy / "data" / "train.parquet").write_bytes(b"another cohort")
    assert status(copy)["train-policy"] == f"{copy / 'data' / 'train.parquet'} changed since it ran"
    assert status(tmp_path / "runs" / "small")["train-policy"] is None
    result = runner.invoke(app, ["status", "--run", str(copy)], terminal_width=200)
    assert result.exit_code == 0 and "next: sepsis-rl train-policy" in result.output, result.output


def test_the_table_fits_100_columns_and_shows_the_steps(chain):
    """A long cohort path in the settings and a long stale reason wrap; nothing is cut."""
    run, _, train = chain
    cohort = write(run.root.parent / ("a-long-folder-name-" * 4) / "cohort.csv", "icustayid\n1\n")
    record_stage(run, "preprocess", {"input": str(cohort), "format": "hourly"}, 0, [cohort], [train])
    config = {"algo": "d3qn-ec", "reward": "preference", "seeds": [0, 1], "steps": 500, "name": None}
    record_stage(run, "train-policy", config, 0, [train], [run.policies / "d3qn-ec-preference-s0"])
    cohort.write_text("icustayid\n2\n")
    text = run_status(StatusConfig(), run)
    table = text.splitlines()[1:-1]  # between the run line and the command to copy
    assert max(len(line) for line in table) <= 100
    assert "steps=500" in text
    why = next(index for index, line in enumerate(table) if line.startswith("    why: "))
    reason = "".join(line.strip() for line in table[why : why + 2])  # wrapped, not cut
    assert reason.replace(" ", "") == f"why: {cohort} changed since it ran".replace(" ", "")
