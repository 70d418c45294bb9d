"""What the hardening tests and `benchmarks/reliability.py` share: real `sepsis-rl` subprocesses,
a process that holds a run's lock, SIGKILL when a stage's progress shows, and snapshots of a run folder."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet
import torch

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-c", "from cli.main import app; app()"]
ENVIRONMENT = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
# holds `DIR/.lock` as the command given, prints "held", then sleeps until killed
HOLD_LOCK = (
    "import sys, time; from pathlib import Path; from pipelines.run.artifacts import RunFolder\n"
    "with RunFolder(Path(sys.argv[1])).lock(sys.argv[2]):\n"
    "    print('held', flush=True); time.sleep(600)"
)


def sepsis_rl(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """`sepsis-rl ARGS` in a fresh process (as a user runs it), its output captured."""
    return subprocess.run(
        [*CLI, *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=ENVIRONMENT
    )


def start_sepsis_rl(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*CLI, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=ENVIRONMENT
    )


def hold_lock(run: Path, command: str) -> subprocess.Popen:
    """A process holding `run`'s lock as `command`, returned once it holds it."""
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(run), command],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env=ENVIRONMENT,
    )
    assert holder.stdout.readline().strip() == "held"
    return holder


def dead_pid() -> int:
    """The pid of a process that has exited."""
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


def kill_when(process: subprocess.Popen, run: Path, pattern: str, timeout: float = 600) -> bool:
    """SIGKILL `process` as soon as a path matching the glob `pattern` appears under `run` (a sign of
    the stage's progress: a checkpoint, a first output); whether it was killed rather than ended."""
    deadline = time.monotonic() + timeout
    while process.poll() is None:
        if next(run.glob(pattern), None) is not None:
            process.send_signal(signal.SIGKILL)
            process.wait()
            return process.returncode == -signal.SIGKILL
        assert time.monotonic() < deadline, f"{pattern} did not appear under {run}"
        time.sleep(0.002)
    return False


TIMING_COLUMNS = ("wall_seconds", "steps_per_second")  # how fast, not what: they differ run to run


def run_files(run: Path, copied_from: Path | None = None) -> dict[str, str]:
    """sha256 of every file of the run a user sees (hidden checkpoints, caches and the lock aside),
    by path relative to the run, with the run's own path and name written as DIR (two runs live in
    two folders), and those of `copied_from` (the run it was copied from, whose files name it) too,
    and timing columns (and an online seed's timing keys) left out; the manifest, which holds
    times, is checked apart, and an evaluate's timing.json (wall times and cache counts only) is left out."""
    digests = {}
    for path in sorted(run.rglob("*")):
        relative = path.relative_to(run)
        if (
            not path.is_file()
            or path.name in ("manifest.json", "timing.json")
            or any(p.startswith(".") for p in relative.parts)
        ):
            continue
        data = path.read_bytes()
        if path.suffix == ".csv" and any(
            column.encode() in data.split(b"\n")[0] for column in TIMING_COLUMNS
        ):
            frame = pd.read_csv(path)
            data = frame.drop(columns=[c for c in TIMING_COLUMNS if c in frame]).to_csv(index=False).encode()
        if path.suffix == ".json" and path.parent.name == "seeds":  # an online run's seed: its speed too
            stored = {key: value for key, value in json.loads(data).items() if key not in TIMING_COLUMNS}
            data = json.dumps(stored, sort_keys=True).encode()
        if path.suffix in (".json", ".md", ".csv"):
            for folder in (run,) if copied_from is None else (run, copied_from):
                data = data.replace(str(folder).encode(), b"DIR").replace(folder.name.encode(), b"DIR")
        digests[str(relative)] = hashlib.sha256(data).hexdigest()
    return digests


def unreadable_artifacts(run: Path) -> list[str]:
    """Every visible artifact that does not load whole: a partial file under a final name."""
    bad = []
    for path in sorted(run.rglob("*")):
        if not path.is_file() or any(part.startswith(".") for part in path.relative_to(run).parts):
            continue
        try:
            if path.suffix == ".json":
                json.loads(path.read_text())
            elif path.suffix == ".parquet":
                pyarrow.parquet.read_table(path)
            elif path.suffix == ".pt":
                torch.load(path, weights_only=True)
            elif path.suffix == ".png":
                assert path.read_bytes().endswith(b"IEND\xaeB`\x82")
            elif path.suffix in (".csv", ".md"):
                assert path.read_bytes().endswith(b"\n")
        except Exception:
            bad.append(str(path.relative_to(run)))
    return bad


def leftover_temporaries(run: Path) -> list[str]:
    return [str(path.relative_to(run)) for path in run.rglob(".*.tmp")]


def wait_for(path: Path, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert time.monotonic() < deadline, f"{path} did not appear"
        time.sleep(0.05)
