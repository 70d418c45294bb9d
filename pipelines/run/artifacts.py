"""The run folder: its paths, atomic writes, input hashes and the run manifest.

Every artifact is written to a temporary file in the same folder and renamed into place, so a
crash never leaves a half-written file under the final name. Every stage appends one entry to
`manifest.json`: its config, seed, input hashes, package versions and git commit. A command that
writes the run folder holds `DIR/.lock` while it runs (`RunFolder.lock`), and a stage that can be
resumed keeps its checkpoint through `checkpoint`.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Iterator

import pandas as pd
import pyarrow.parquet

from sepsis_rl.errors import UserInputError
from sepsis_rl.files import TEMPORARY_GLOB, atomic_path
from sepsis_rl.runtime import save_tensors

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class RunFolder:
    """Paths of one run, as fixed by the design (`DIR/data`, `DIR/reward`, `DIR/policies`, ...)."""

    root: Path

    @property
    def data(self) -> Path:
        return self.root / "data"

    @property
    def relabelled(self) -> Path:
        return self.data / "relabelled"

    @property
    def reward(self) -> Path:
        return self.root / "reward"

    @property
    def policies(self) -> Path:
        return self.root / "policies"

    @property
    def eval(self) -> Path:
        return self.root / "eval"

    @property
    def maze(self) -> Path:
        return self.root / "maze"

    @property
    def manifest(self) -> Path:
        return self.root / "manifest.json"

    @property
    def transform(self) -> Path:
        return self.data / "transform.json"

    def split(self, name: str, relabelled: bool = False) -> Path:
        return (self.relabelled if relabelled else self.data) / f"{name}.parquet"

    def table_with_column(self, split: str, column: str) -> Path | None:
        """The split's table that holds `column`: the relabelled one (learned rewards), else the
        preprocessed one (terminal, hand); None when neither exists with it."""
        for table in (self.split(split, relabelled=True), self.split(split)):
            if table.is_file() and column in pyarrow.parquet.read_schema(table).names:
                return table
        return None

    def require(self, path: Path, made_by: str) -> Path:
        """The path if it exists, else a one-line error telling which command makes it."""
        if not path.exists():
            raise UserInputError(f"{path}: not found; run `sepsis-rl {made_by} --run {self.root}` first")
        return path

    @property
    def lock_file(self) -> Path:
        return self.root / ".lock"

    @contextmanager
    def lock(self, command: str | None = None) -> Iterator[RunFolder]:
        """Hold `DIR/.lock` while a command writes this run: a second writer gets a one-line error
        naming the running command (`command`, default this process's command line).

        The lock is an flock on the file, which the kernel drops however its process ends, so a
        lock file left by a killed command (its pid dead) is simply taken over, and the temporary
        files that command's interrupted atomic writes left are removed. The manifest is read
        first: a corrupt one is an error before the command does any work it could not record."""
        command = command or shlex.join(["sepsis-rl", *sys.argv[1:]])
        created = not self.root.exists()
        handle = self._acquire_lock()
        try:
            left_by = _lock_holder(handle)
            if left_by:  # a killed holder's lock: its interrupted atomic writes left temporary files
                for temporary in list(self.root.rglob(TEMPORARY_GLOB)):
                    shutil.rmtree(temporary, ignore_errors=True)
            handle.seek(0)
            handle.truncate()
            holder = {"pid": os.getpid(), "command": command, "started_at": _now()}
            handle.write(json.dumps(holder) + "\n")
            handle.flush()
            read_manifest(self)  # a bad manifest stops the command now, not after hours of work
            yield self
        finally:
            self.lock_file.unlink(missing_ok=True)
            handle.close()
            if created and not any(self.root.iterdir()):
                self.root.rmdir()  # a command that failed at once leaves no empty run folder

    def _acquire_lock(self):
        """The open lock file, flocked by this process; the running holder's command as an error."""
        while True:
            try:
                self.root.mkdir(parents=True, exist_ok=True)
                handle = open(self.lock_file, "a+")
            except OSError as error:
                raise UserInputError(
                    f"--run {self.root}: cannot write the run folder ({error.strerror})"
                ) from None
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _lock_holder(handle, wait=True)
                handle.close()
                running = (
                    f"`{holder['command']}` (pid {holder['pid']}, since {holder['started_at']})"
                    if holder
                    else "another command"
                )
                raise UserInputError(
                    f"--run {self.root}: in use by {running}; wait for it to finish or use another --run"
                ) from None
            # the holder before us may have removed the file between our open and our flock
            if self.lock_file.exists() and os.stat(self.lock_file).st_ino == os.fstat(handle.fileno()).st_ino:
                return handle
            handle.close()


def write_text(path: Path | str, text: str) -> Path:
    with atomic_path(path) as temporary:
        temporary.write_text(text)
    return Path(path)


def write_json(path: Path | str, payload: Any) -> Path:
    return write_text(path, json.dumps(payload, indent=2, sort_keys=False, default=_json_default) + "\n")


def write_parquet(path: Path | str, frame: pd.DataFrame) -> Path:
    with atomic_path(path) as temporary:
        frame.to_parquet(temporary, index=False)
    return Path(path)


def write_table(path: Path | str, frame: pd.DataFrame) -> Path:
    """CSV or parquet by the file's suffix."""
    suffix = Path(path).suffix.lower()
    if suffix == ".parquet":
        return write_parquet(path, frame)
    if suffix == ".csv":
        with atomic_path(path) as temporary:
            frame.to_csv(temporary, index=False)
        return Path(path)
    raise UserInputError(f"--out {path}: unknown suffix {suffix!r} (use .csv or .parquet)")


@contextmanager
def staged_folders(finals: list[Path], carried: tuple[str, ...] = ()) -> Iterator[list[Path]]:
    """One temporary folder beside each of `finals` to write it in full; when the block succeeds
    each replaces its final folder, keeping the entries named in `carried` of the folder it
    replaces. Record the folders in the manifest at the end of the block: a folder in place then
    always has its entry. A failure leaves no folder; a kill leaves only the temporary ones, which
    the run's next lock removes (`TEMPORARY_GLOB`)."""
    staged = []
    try:
        for final in finals:
            final.parent.mkdir(parents=True, exist_ok=True)
            staged.append(Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)))
        yield staged
        for temporary, final in zip(staged, finals):
            for name in carried:
                if (final / name).exists():
                    os.replace(final / name, temporary / name)
            shutil.rmtree(final, ignore_errors=True)
            os.replace(temporary, final)
    finally:
        for temporary in staged:
            shutil.rmtree(temporary, ignore_errors=True)


def save_figure(path: Path | str, figure: Any) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    import matplotlib.pyplot as plt

    with atomic_path(path) as temporary:
        figure.savefig(temporary, format="png", dpi=110, bbox_inches="tight")
    plt.close(figure)
    return Path(path)


def file_sha256(path: Path | str) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def package_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in ("sepsis-rl", "torch", "numpy", "pandas", "pyarrow", "scikit-learn", "pydantic"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return versions


def git_commit() -> str | None:
    try:
        result = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return result.stdout.strip() or None


def record_stage(
    run: RunFolder,
    stage: str,
    config: Any,
    seed: int | None,
    inputs: list[Path] | None = None,
    outputs: list[Path] | None = None,
) -> dict[str, Any]:
    """Append this stage's entry to the run manifest (rewritten atomically) and return it. Paths
    inside the run folder are stored relative to it (`manifest_path`), so the manifest holds
    wherever the folder is copied or moved and whatever the working directory."""
    entry = {
        "stage": stage,
        "finished_at": _now(),
        "config": config.model_dump(mode="json") if hasattr(config, "model_dump") else config,
        "seed": seed,
        "inputs": {
            manifest_path(run, path): file_sha256(path) for path in inputs or [] if Path(path).is_file()
        },
        "outputs": [manifest_path(run, path) for path in outputs or []],
        "versions": package_versions(),
        "git_commit": git_commit(),
    }
    run.root.mkdir(parents=True, exist_ok=True)
    with open(run.root / ".manifest.lock", "a") as guard:  # parallel workers of one run append in turn
        fcntl.flock(guard, fcntl.LOCK_EX)
        manifest = read_manifest(run)
        manifest["stages"].append(entry)
        write_json(run.manifest, manifest)
    return entry


def read_manifest(run: RunFolder) -> dict[str, Any]:
    """DIR/manifest.json (`{"stages": []}` before the first stage); one that is not JSON, or not
    a list of stage entries, is a one-line error naming it."""
    if not run.manifest.exists():
        return {"stages": []}
    try:
        manifest = json.loads(run.manifest.read_text())
        entries = manifest["stages"]
        if not isinstance(entries, list) or not all(
            isinstance(entry, dict)
            and isinstance(entry.get("stage"), str)
            and isinstance(entry.get("outputs"), list)
            for entry in entries
        ):
            raise ValueError("stages: not a list of entries, each with its stage and outputs")
    except (ValueError, UnicodeDecodeError, KeyError, TypeError) as error:  # JSONDecodeError too
        raise UserInputError(
            f"{run.manifest}: not a run manifest ({error}); move it aside to start the run's record afresh"
        ) from None
    return manifest


def manifest_path(run: RunFolder, path: Path | str) -> str:
    """`path` as the manifest stores it: relative to the run folder when inside it, else absolute.
    Links are not followed: a run's linked tables (a grid setting's) stay its own."""
    absolute = Path(os.path.abspath(path))
    root = Path(os.path.abspath(run.root))
    return absolute.relative_to(root).as_posix() if absolute.is_relative_to(root) else str(absolute)


def resolve_manifest_path(run: RunFolder, stored: str) -> Path:
    """A path of the manifest, against the run folder (wherever it is now)."""
    return run.root / stored


def checkpoint(
    path: Path, settings: dict[str, Any], resume: bool, device: Any = "cpu"
) -> tuple[dict[str, Any] | None, Callable[[dict[str, Any]], None]]:
    """A resumable stage's checkpoint at `path`: the state to resume from (None: start afresh; only
    with `resume`) and the function that saves a state there, atomically, with the `settings` a
    resume must share (a checkpoint of other settings is an error, not a silent mix)."""
    import torch  # here, so that the lock and the writers load without it

    resume_from = None
    if resume and path.is_file():
        try:
            resume_from = torch.load(path, map_location=device, weights_only=True)
        except Exception as error:  # torch raises several types for a damaged file
            raise UserInputError(
                f"--resume: {path} is not a readable checkpoint ({str(error).splitlines()[0]}); "
                "rerun without --resume to start again"
            ) from None
        if not isinstance(resume_from, dict) or resume_from.get("config") != settings:
            raise UserInputError(
                f"--resume: {path} was written with other settings; rerun without --resume to start again"
            )

    def save_checkpoint(state: dict[str, Any]) -> None:
        save_tensors({**state, "config": settings}, path)

    return resume_from, save_checkpoint


def _lock_holder(handle: Any, wait: bool = False) -> dict[str, Any] | None:
    """The pid, command and start of the lock's holder, as written in the file; None when empty or
    unreadable (with `wait`, read again for a moment: the holder writes it just after its flock)."""
    for _ in range(20 if wait else 1):
        handle.seek(0)
        try:
            holder = json.loads(handle.read())
            if isinstance(holder, dict) and {"pid", "command", "started_at"} <= holder.keys():
                return holder
        except ValueError:
            pass
        if wait:
            time.sleep(0.05)
    return None


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
