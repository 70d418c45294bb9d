"""One run folder, two commands: the writer holds DIR/.lock; a second one gets one line naming it."""

import json
import os
import subprocess
import sys

import pytest

from pipelines.run.artifacts import RunFolder
from sepsis_rl.errors import UserInputError
from tests.hardening.harness import ENVIRONMENT, ROOT, dead_pid, hold_lock, sepsis_rl


def test_a_second_writer_is_refused_naming_the_running_command(tmp_path):
    run = RunFolder(tmp_path / "run")
    holder = hold_lock(run.root, "sepsis-rl train-policy --run x --steps 9")
    try:
        with pytest.raises(UserInputError) as refused:
            with run.lock("sepsis-rl relabel"):
                pass
        message = str(refused.value)
        assert "in use by `sepsis-rl train-policy --run x --steps 9`" in message
        assert f"pid {holder.pid}" in message and "\n" not in message
    finally:
        holder.kill()
        holder.wait()


def test_the_lock_holds_pid_and_command_and_is_gone_after(tmp_path):
    run = RunFolder(tmp_path / "run")
    with run.lock("sepsis-rl fit-reward --run run"):
        holder = json.loads(run.lock_file.read_text())
        assert holder["pid"] == os.getpid() and holder["command"] == "sepsis-rl fit-reward --run run"
    assert not run.lock_file.exists()
    with run.lock("again"):  # released: the next writer gets it
        pass


def test_a_stale_lock_of_a_dead_pid_is_taken_over_and_its_temporaries_removed(tmp_path):
    run = RunFolder(tmp_path / "run")
    run.data.mkdir(parents=True)
    left = {"pid": dead_pid(), "command": "sepsis-rl preprocess", "started_at": "2020-01-01T00:00:00"}
    run.lock_file.write_text(json.dumps(left))
    (run.data / ".train.parquet.k3j2.tmp").mkdir()
    (run.data / ".train.parquet.k3j2.tmp" / "train.parquet").write_bytes(b"PAR1 half")
    (run.data / "train.parquet").write_bytes(b"kept")
    with run.lock("sepsis-rl preprocess --run run"):
        assert json.loads(run.lock_file.read_text())["pid"] == os.getpid()
    assert sorted(path.name for path in run.data.iterdir()) == ["train.parquet"]


def test_a_killed_holder_leaves_a_lock_the_next_writer_takes(tmp_path):
    run = RunFolder(tmp_path / "run")
    holder = hold_lock(run.root, "sepsis-rl evaluate")
    holder.kill()
    holder.wait()
    assert run.lock_file.exists()  # SIGKILL runs no clean-up
    with run.lock("sepsis-rl evaluate"):
        pass


def test_a_failing_command_releases_the_lock_and_leaves_no_empty_folder(tmp_path):
    run = RunFolder(tmp_path / "missing")
    with pytest.raises(UserInputError):
        with run.lock("sepsis-rl relabel"):
            run.require(run.split("train"), "preprocess")
    assert not run.root.exists()


def test_an_unwritable_run_folder_is_one_line_naming_the_option():
    with pytest.raises(UserInputError, match=r"^--run /proc/nope: cannot write the run folder"):
        with RunFolder(ROOT / "/proc/nope").lock():
            pass


RACE = (
    "import sys, time; from pathlib import Path; from pipelines.run.artifacts import RunFolder\n"
    "from sepsis_rl.errors import UserInputError\n"
    "sys.stdin.readline()\n"  # all start together
    "try:\n"
    "    with RunFolder(Path(sys.argv[1])).lock('racer'):\n"
    "        print('won', flush=True); time.sleep(1.5)\n"
    "except UserInputError:\n"
    "    print('refused', flush=True)"
)


@pytest.mark.slow
def test_of_racing_writers_exactly_one_wins(tmp_path):
    racers = [
        subprocess.Popen(
            [sys.executable, "-c", RACE, str(tmp_path / "run")],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            env=ENVIRONMENT,
        )
        for _ in range(4)
    ]
    for racer in racers:
        racer.stdin.write("go\n")
        racer.stdin.flush()
    outcomes = sorted(racer.communicate(timeout=60)[0].strip() for racer in racers)
    assert outcomes == ["refused", "refused", "refused", "won"]


@pytest.mark.slow
def test_two_real_commands_on_one_run(tmp_path):
    """A real `sepsis-rl` command refused while another holds the run: one line, exit code 2."""
    run = tmp_path / "run"
    holder = hold_lock(run, f"sepsis-rl fit-reward --run {run}")
    try:
        refused = sepsis_rl("relabel", "--run", str(run))
    finally:
        holder.kill()
        holder.wait()
    assert refused.returncode == 2
    assert (
        refused.stderr.strip().splitlines() == [refused.stderr.strip()]
        and f"in use by `sepsis-rl fit-reward --run {run}` (pid {holder.pid}" in refused.stderr
    )
    done = sepsis_rl("relabel", "--run", str(run))  # the lock of the killed holder is taken over
    assert done.returncode == 2 and "in use" not in done.stderr and "fit-reward --run" in done.stderr
