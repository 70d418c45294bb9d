"""The run folder: its paths, atomic writes, input hashes and the run manifest.

Every artifact is written to a temporary file in the same folder and renamed into place, so a
crash never leaves a half-written file under the final name. Every stage appends one entry to
`manifest.json`: its config, seed, input hashes, package versions and git commit.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import subprocess
from dataclasses import dataclass
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

import pandas as pd

from sepsis_rl.errors import UserInputError
from sepsis_rl.files import atomic_path

DEFAULT_RUN = Path("runs/default")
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

    def require(self, path: Path, made_by: str) -> Path:
        """The path if it exists, else a one-line error telling which command makes it."""
        if not path.exists():
            raise UserInputError(f"{path}: not found; run `sepsis-rl {made_by} --run {self.root}` first")
        return path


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
    """Append this stage's entry to the run manifest (rewritten atomically) and return it."""
    entry = {
        "stage": stage,
        "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "config": config.model_dump(mode="json") if hasattr(config, "model_dump") else config,
        "seed": seed,
        "inputs": {str(path): file_sha256(path) for path in inputs or [] if Path(path).is_file()},
        "outputs": [str(path) for path in outputs or []],
        "versions": package_versions(),
        "git_commit": git_commit(),
    }
    manifest = {"stages": []}
    if run.manifest.exists():
        manifest = json.loads(run.manifest.read_text())
    manifest["stages"].append(entry)
    write_json(run.manifest, manifest)
    return entry


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def report_arguments(doc: str, name: str, only_help: str) -> argparse.Namespace:
    """The command line every report generator (`python -m pipelines.<name>`) shares."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--config", type=Path, default=Path(f"pipelines/configs/{name}.toml"))
    parser.add_argument("--run", type=Path, default=Path("runs/policy-quality"))
    parser.add_argument("--out", type=Path, default=Path("reports"))
    parser.add_argument(
        "--only",
        default=None,
        help=f"{only_help} (no report): two processes with disjoint globs share the two cores",
    )
    parser.add_argument("--quiet", action="store_true")
    return parser.parse_args()
